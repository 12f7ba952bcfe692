//! Real iceoryx2 services and real zenoh sessions on loopback.

use std::time::{Duration, Instant};

use boresight_schemas::jsonl::parse_line;
use boresight_schemas::wire::{decode_message, encode};
use boresight_schemas::{Message, VehicleId};
use boresight_transport::names::Names;
use boresight_transport::shm::{OwnPublisher, OwnSubscriber, node};
use boresight_transport::zconfig::{ZenohSettings, locators};

fn unique_root(tag: &str) -> Names {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    Names::new(format!(
        "bstest/{tag}-{}-{}",
        std::process::id(),
        nanos % 1_000_000_000
    ))
}

fn samples() -> Vec<Message> {
    [
        r#"{"type":"camera","vehicle":"uav-1","stamp_ns":0,"focal_length_m":0.025,"pixel_pitch_m":[2.9e-6,2.9e-6],"resolution_px":[1920,1080],"principal_point_px":[959.5,539.5]}"#,
        r#"{"type":"mount","vehicle":"uav-1","stamp_ns":0,"lever_arm_m":[0.8,0.0,0.2]}"#,
        r#"{"type":"attitude","vehicle":"uav-1","stamp_ns":17,"yaw_rad":0.1,"pitch_rad":0.03,"roll_rad":-0.01}"#,
        r#"{"type":"gimbal","vehicle":"uav-1","stamp_ns":18,"yaw_rad":0.2,"pitch_rad":-0.4,"roll_rad":0.0}"#,
        r#"{"type":"geo","vehicle":"uav-1","stamp_ns":19,"lat_deg":31.46,"lon_deg":104.68,"alt_m":720.0,"vel_ned_mps":[25.0,0.0,0.0]}"#,
        r#"{"type":"track","vehicle":"uav-1","stamp_ns":20,"target":"ugv-1","pixel":[1003.2,551.7]}"#,
    ]
    .iter()
    .map(|l| parse_line(l).unwrap())
    .collect()
}

#[test]
fn own_streams_round_trip_over_iceoryx2() {
    let names = unique_root("shm");
    let uav = VehicleId::new("uav-1").unwrap();
    let node = node("roundtrip").unwrap();
    let subscriber = OwnSubscriber::new(&node, &names, &uav).unwrap();
    let publisher = OwnPublisher::new(&node, &names, &uav).unwrap();
    let sent = samples();
    for m in &sent {
        assert!(publisher.publish(m).unwrap());
    }
    // Another vehicle's message is not published on this vehicle's services.
    let mut other = sent[2].clone();
    if let Message::Attitude(a) = &mut other {
        a.vehicle = VehicleId::new("uav-2").unwrap();
    }
    assert!(!publisher.publish(&other).unwrap());
    let mut got = Vec::new();
    subscriber.drain(|m| got.push(m.unwrap())).unwrap();
    got.sort_by_key(|m| m.stamp_ns());
    assert_eq!(got, sent);
}

#[tokio::test(flavor = "multi_thread")]
async fn geo_crosses_two_zenoh_sessions_on_loopback() {
    let names = unique_root("zenoh");
    let a = zenoh::open(ZenohSettings::loopback(vec![]).to_zenoh().unwrap())
        .await
        .unwrap();
    let seed = locators(&a).await;
    assert!(
        seed.iter().all(|l| l.starts_with("tcp/127.0.0.1:")),
        "{seed:?}"
    );
    let b = zenoh::open(ZenohSettings::loopback(seed).to_zenoh().unwrap())
        .await
        .unwrap();
    let uav = VehicleId::new("uav-1").unwrap();
    let sub = a.declare_subscriber(names.geo(&uav)).await.unwrap();
    let geo = samples().remove(4);
    let bytes = encode(&geo).unwrap();
    // Publish until the subscription has propagated (bounded).
    let start = Instant::now();
    let received = loop {
        b.put(names.geo(&uav), bytes.clone()).await.unwrap();
        if let Ok(Ok(sample)) =
            tokio::time::timeout(Duration::from_millis(200), sub.recv_async()).await
        {
            break sample;
        }
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "no sample within 10 s"
        );
    };
    let payload = received.payload().to_bytes();
    assert_eq!(decode_message(&payload).unwrap(), geo);
    assert_eq!(names.vehicle_of(received.key_expr().as_str()), Some(uav));
    b.close().await.unwrap();
    a.close().await.unwrap();
}
