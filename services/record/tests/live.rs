//! The live recorder over real zenoh (127.0.0.1, multicast off, a root of this test's
//! own): what a peer publishes while it records is in the file, checked with the mcap
//! crate's own reader (summary, counts, values); it stops at its duration with a finished
//! file, and payloads that are not believed are counted, not recorded.

use std::time::Duration;

use boresight_record::live::{Options, record};
use boresight_schemas::fate::{FrameReject, Stream};
use boresight_schemas::{Calibration, Geo, Message, Status, VehicleId};
use boresight_transport::bus::Bus;
use boresight_transport::names::Names;
use boresight_transport::zconfig::ZenohSettings;

fn calibration(k: u64) -> Calibration {
    let half = 0.01 * k as f64;
    Calibration {
        vehicle: VehicleId::new("uav-1").unwrap(),
        stamp_ns: 1_780_000_000_000_000_000 + k,
        pod_from_body_wxyz: [half.cos(), 0.0, 0.0, half.sin()],
        yaw_rad: 2.0 * half,
        pitch_rad: 0.0,
        roll_rad: 0.0,
        sigma_rad: [1e-3, 2e-3, 3e-3],
        observable: true,
        held_axis_body: None,
        converged: k > 2,
        change_detected: false,
        observations_used: 100 * k,
        observations_rejected: 0,
        statistical_yaw_rad: 0.0,
        statistical_pitch_rad: 0.0,
        suspect_targets: Vec::new(),
        time_offsets_s: None,
        targets: vec![],
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn what_a_peer_publishes_is_in_the_finished_file() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("live.mcap");
    let names = Names::new(format!("rectest/{}", std::process::id()));
    let peer = Bus::open(&ZenohSettings::loopback(vec![]), names.clone())
        .await
        .unwrap();
    let options = Options {
        out: out.clone(),
        zenoh: ZenohSettings::loopback(peer.locators().await),
        names: names.clone(),
        own: None,
        duration: Some(Duration::from_secs(4)),
        flush_period: Duration::from_millis(200),
    };
    let (ready_tx, ready_rx) = tokio::sync::oneshot::channel();
    let recorder = tokio::spawn(record(options, std::future::pending(), move |_| {
        let _ = ready_tx.send(());
    }));
    tokio::time::timeout(Duration::from_secs(20), ready_rx)
        .await
        .expect("the recorder subscribes in time")
        .unwrap();
    // Let the sessions learn of each other's subscriptions before publishing.
    tokio::time::sleep(Duration::from_millis(500)).await;

    let uav = VehicleId::new("uav-1").unwrap();
    let ugv = VehicleId::new("ugv-1").unwrap();
    let calibrations = peer.publisher::<Calibration>(&uav).await.unwrap();
    let statuses = peer.publisher::<Status>(&uav).await.unwrap();
    let geo = peer.publisher::<Message>(&ugv).await.unwrap();
    for k in 1..=5 {
        calibrations.put(&calibration(k)).await.unwrap();
    }
    statuses
        .put(&Status {
            vehicle: uav.clone(),
            stamp_ns: 7,
            current_target: Some(ugv.clone()),
            subscribed_targets: vec![ugv.clone()],
            lost_targets: vec![],
            own_messages: 1,
            peer_fixes: 2,
            bad_payloads: 0,
            rejected: vec![(FrameReject::NotBracketed(Stream::Gimbal), 3)],
            suspect_targets: vec![],
            rejected_samples: vec![],
            lost_own_samples: 0,
            multiple_producers: vec![],
            state_write_failures: 0,
            state_write_error: None,
        })
        .await
        .unwrap();
    let fix = Message::Geo(Geo {
        vehicle: ugv.clone(),
        stamp_ns: 1_780_000_000_500_000_000,
        lat_deg: 31.5,
        lon_deg: 104.5,
        alt_m: 500.0,
        vel_ned_mps: Some([1.0, 0.0, 0.0]),
        h_acc_m: Some(1.0),
        v_acc_m: Some(2.0),
    });
    geo.put(&fix).await.unwrap();
    // Not believed: garbage on a calibration key.
    peer.session()
        .put(names.calibration(&ugv), b"garbage".to_vec())
        .await
        .unwrap();

    let report = tokio::time::timeout(Duration::from_secs(30), recorder)
        .await
        .expect("the recorder stops at its duration")
        .unwrap()
        .unwrap();
    assert_eq!(report.bad_payloads, 1, "{report:?}");
    let counts = &report.counts.per_topic;
    assert_eq!(counts["/uav-1/calibration"], 5, "{counts:?}");
    assert_eq!(counts["/uav-1/calibration/transform"], 5);
    assert_eq!(counts["/uav-1/status"], 1);
    assert_eq!(counts["/ugv-1/geo"], 1);
    assert_eq!(counts["/ugv-1/message/geo"], 1);

    // The file, with the mcap crate's own reader: finished, indexed, the same counts.
    let bytes = std::fs::read(&out).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
    let stats = summary.stats.expect("statistics");
    assert_eq!(stats.message_count, report.counts.total());
    assert!(!summary.chunk_indexes.is_empty());
    let mut transforms = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if m.channel.topic == "/uav-1/calibration/transform" {
            let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            transforms.push(v["rotation"]["z"].as_f64().unwrap());
        }
    }
    // The pod's pose in the body frame: the inverse rotation, in publication order.
    let want: Vec<f64> = (1..=5).map(|k| -(0.01 * k as f64).sin()).collect();
    assert_eq!(transforms.len(), 5);
    for (got, want) in transforms.iter().zip(&want) {
        assert!((got - want).abs() < 1e-12, "{transforms:?} vs {want:?}");
    }
    // boresight reads the fix back as the message that was sent.
    let back = boresight_record::read_file(&out).unwrap();
    assert!(back.finished && back.cut_short.is_none(), "{back:?}");
    assert_eq!(back.messages, vec![fix]);
    peer.close().await.unwrap();
}
