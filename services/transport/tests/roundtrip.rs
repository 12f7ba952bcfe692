//! Real iceoryx2 services and real zenoh sessions on loopback.

use std::time::{Duration, Instant};

use boresight_schemas::MessageKind;
use boresight_schemas::jsonl::parse_line;
use boresight_schemas::wire::{decode_message, encode};
use boresight_schemas::{Message, VehicleId};
use boresight_transport::names::Names;
use boresight_transport::shm::{
    FleetPublisher, FleetSubscriber, OwnPublisher, OwnSubscriber, StreamEvent, StreamNote, node,
};
use boresight_transport::zconfig::{ZenohSettings, locators};
use zenoh::Wait;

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
    let mut subscriber = OwnSubscriber::new(&node, &names, &uav).unwrap();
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

/// The `k`-th attitude sample of `vehicle`.
fn attitude(vehicle: &str, k: u64) -> Message {
    parse_line(&format!(
        r#"{{"type":"attitude","vehicle":"{vehicle}","stamp_ns":{},"yaw_rad":0.1,"pitch_rad":0.0,"roll_rad":0.0}}"#,
        1_700_000_000_000_000_000 + k * 10_000_000
    ))
    .unwrap()
}

fn several(notes: &[StreamNote]) -> Vec<(Option<String>, MessageKind)> {
    notes
        .iter()
        .filter(|n| n.event == StreamEvent::SeveralProducers)
        .map(|n| (n.vehicle.as_ref().map(|v| v.to_string()), n.stream))
        .collect()
}

fn lost(notes: &[StreamNote]) -> u64 {
    notes
        .iter()
        .map(|n| match n.event {
            StreamEvent::Lost(k) => k,
            StreamEvent::SeveralProducers => 0,
        })
        .sum()
}

#[test]
fn a_subscriber_that_falls_behind_counts_exactly_what_it_lost() {
    let names = unique_root("lost");
    let uav = VehicleId::new("uav-1").unwrap();
    let node = node("lost").unwrap();
    let mut subscriber = OwnSubscriber::new(&node, &names, &uav).unwrap();
    let publisher = OwnPublisher::new(&node, &names, &uav).unwrap();
    let mut received = 0u64;
    let mut notes = Vec::new();
    // One sample first, so that the publisher is known before the gap.
    publisher.publish(&attitude("uav-1", 0)).unwrap();
    subscriber.drain(|_| received += 1).unwrap();
    // Far more than the subscriber's buffer, unread: safe overflow drops the oldest.
    let sent = 2_000u64;
    for k in 1..=sent {
        publisher.publish(&attitude("uav-1", k)).unwrap();
    }
    subscriber.drain(|_| received += 1).unwrap();
    subscriber.take_notes(&mut notes);
    let lost = lost(&notes);
    assert!(lost > 0, "the buffer overflowed, yet nothing counted lost");
    assert_eq!(
        received + lost,
        sent + 1,
        "every sample is received or counted lost"
    );
    assert!(notes.iter().all(|n| n.stream == MessageKind::Attitude));
    assert!(several(&notes).is_empty(), "one producer: {notes:?}");
    // Read in time, nothing more is lost.
    notes.clear();
    for k in 0..100 {
        publisher.publish(&attitude("uav-1", sent + 1 + k)).unwrap();
        subscriber.drain(|_| ()).unwrap();
    }
    subscriber.take_notes(&mut notes);
    assert!(notes.is_empty(), "{notes:?}");
}

#[test]
fn a_second_producer_is_reported_and_a_restart_is_not() {
    let names = unique_root("producers");
    let uav = VehicleId::new("uav-1").unwrap();
    let node = node("producers").unwrap();
    let mut subscriber = OwnSubscriber::new(&node, &names, &uav).unwrap();
    let mut notes = Vec::new();
    // A producer, then its restart: a new publisher, the old one gone.
    for round in 0..2 {
        let publisher = OwnPublisher::new(&node, &names, &uav).unwrap();
        for k in 0..50 {
            publisher
                .publish(&attitude("uav-1", round * 100 + k))
                .unwrap();
            subscriber.drain(|_| ()).unwrap();
        }
    }
    subscriber.take_notes(&mut notes);
    assert!(
        several(&notes).is_empty(),
        "a restart is not a second producer: {notes:?}"
    );
    assert_eq!(lost(&notes), 0);
    // Two at once, interleaved.
    let first = OwnPublisher::new(&node, &names, &uav).unwrap();
    let second = OwnPublisher::new(&node, &names, &uav).unwrap();
    for k in 0..20 {
        first.publish(&attitude("uav-1", 1_000 + k)).unwrap();
        second.publish(&attitude("uav-1", 1_000 + k)).unwrap();
        subscriber.drain(|_| ()).unwrap();
    }
    subscriber.take_notes(&mut notes);
    assert_eq!(
        several(&notes),
        vec![(Some("uav-1".to_string()), MessageKind::Attitude)],
        "reported once, for the attitude stream"
    );
}

#[test]
fn fleet_services_report_a_second_producer_per_vehicle_and_losses_per_service() {
    let names = unique_root("fleet-producers");
    let node = node("fleet-producers").unwrap();
    let mut subscriber = FleetSubscriber::new(&node, &names, None).unwrap();
    let mut a = FleetPublisher::new(&node, &names).unwrap();
    let mut b = FleetPublisher::new(&node, &names).unwrap();
    let mut notes = Vec::new();
    // Two producers of different vehicles: what a fleet is, nothing to report.
    for k in 0..20 {
        a.push(&attitude("uav-1", k));
        a.flush().unwrap();
        b.push(&attitude("uav-2", k));
        b.flush().unwrap();
        subscriber.drain(|_, _| ()).unwrap();
    }
    subscriber.take_notes(&mut notes);
    assert!(notes.is_empty(), "{notes:?}");
    // b starts producing uav-1 too.
    for k in 20..40 {
        a.push(&attitude("uav-1", k));
        a.flush().unwrap();
        b.push(&attitude("uav-1", k));
        b.flush().unwrap();
        subscriber.drain(|_, _| ()).unwrap();
    }
    subscriber.take_notes(&mut notes);
    assert_eq!(
        several(&notes),
        vec![(Some("uav-1".to_string()), MessageKind::Attitude)]
    );
    // Slices unread beyond the buffer: the samples of the dropped slices are counted.
    notes.clear();
    let mut received = 0u64;
    let slices = 1_000u64;
    for k in 0..slices {
        a.push(&attitude("uav-1", 100 + 2 * k));
        a.push(&attitude("uav-1", 101 + 2 * k));
        a.flush().unwrap();
    }
    subscriber.drain(|_, _| received += 1).unwrap();
    subscriber.take_notes(&mut notes);
    let lost = lost(&notes);
    assert!(lost > 0);
    assert_eq!(received + lost, 2 * slices);
    assert!(notes.iter().all(|n| n.vehicle.is_none()), "{notes:?}");
}

#[test]
fn a_fleet_batch_larger_than_one_slice_arrives_whole_and_in_order() {
    let names = unique_root("fleet-big");
    let node = node("fleet-big").unwrap();
    let mut subscriber = FleetSubscriber::new(&node, &names, None).unwrap();
    let mut publisher = FleetPublisher::new(&node, &names).unwrap();
    let sent: Vec<Message> = (0..5_000)
        .map(|k| attitude(&format!("uav-{}", k % 7), k))
        .collect();
    for m in &sent {
        publisher.push(m);
    }
    assert_eq!(publisher.flush().unwrap(), sent.len());
    let mut got = Vec::new();
    subscriber.drain(|_, m| got.push(m.unwrap())).unwrap();
    assert_eq!(got, sent);
    let mut notes = Vec::new();
    subscriber.take_notes(&mut notes);
    assert!(notes.is_empty(), "{notes:?}");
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

fn calibration(yaw_rad: f64) -> boresight_schemas::Calibration {
    let half = yaw_rad / 2.0;
    boresight_schemas::Calibration {
        vehicle: VehicleId::new("uav-1").unwrap(),
        stamp_ns: 1_780_000_000_000_000_000,
        pod_from_body_wxyz: [half.cos(), 0.0, 0.0, half.sin()],
        yaw_rad,
        pitch_rad: 0.0,
        roll_rad: 0.0,
        sigma_rad: [1e-3, 2e-3, 3e-3],
        observable: true,
        held_axis_body: None,
        converged: true,
        change_detected: false,
        observations_used: 100,
        observations_rejected: 0,
        statistical_yaw_rad: 0.0,
        statistical_pitch_rad: 0.0,
        targets: vec![],
        suspect_targets: vec![],
        time_offsets_s: None,
    }
}

/// Two queryables answer for uav-1 with different calibrations (a second calibrator, or a
/// forger): the query reports a conflict with both answers and believes neither; the same
/// answer twice is one answer.
#[tokio::test(flavor = "multi_thread")]
async fn different_answers_for_one_vehicle_are_a_conflict() {
    use boresight_transport::bus::{Bus, Latest};
    let names = unique_root("conflict");
    let uav = VehicleId::new("uav-1").unwrap();
    let honest = Bus::open(&ZenohSettings::loopback(vec![]), names.clone())
        .await
        .unwrap();
    let seed = locators(honest.session()).await;
    let other = Bus::open(&ZenohSettings::loopback(seed.clone()), names.clone())
        .await
        .unwrap();
    let asker = Bus::open(&ZenohSettings::loopback(seed), names.clone())
        .await
        .unwrap();
    let latest = |c: &boresight_schemas::Calibration| -> Latest {
        std::sync::Arc::new(std::sync::Mutex::new(Some(encode(c).unwrap())))
    };
    let _a = honest
        .answer_calibration(&uav, latest(&calibration(0.01)))
        .await
        .unwrap();
    let second: Latest = latest(&calibration(0.01));
    let _b = other
        .answer_calibration(&uav, second.clone())
        .await
        .unwrap();
    // Both queryables must be known to the asker before the answer can be judged.
    let wait_for_two = || async {
        let start = Instant::now();
        loop {
            let answers = asker
                .query_calibrations(Some(&uav), Duration::from_secs(2))
                .await
                .unwrap();
            let n = answers.calibrations.len()
                + answers
                    .conflicts
                    .iter()
                    .map(|c| c.answers.len())
                    .sum::<usize>();
            if n >= 1 && start.elapsed() > Duration::from_secs(1) {
                return answers;
            }
            assert!(
                start.elapsed() < Duration::from_secs(20),
                "no answer in 20 s"
            );
        }
    };
    // The same calibration from two places is one answer.
    let same = wait_for_two().await;
    assert_eq!(same.calibrations, vec![calibration(0.01)], "{same:?}");
    assert!(same.conflicts.is_empty(), "{same:?}");
    // A different one is a conflict: neither is believed.
    *second.lock().unwrap() = Some(encode(&calibration(0.2)).unwrap());
    let start = Instant::now();
    let conflict = loop {
        let answers = asker
            .query_calibrations(Some(&uav), Duration::from_secs(2))
            .await
            .unwrap();
        if !answers.conflicts.is_empty() {
            break answers;
        }
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "no conflict in 20 s: {answers:?}"
        );
    };
    assert!(conflict.calibrations.is_empty(), "{conflict:?}");
    let mut yaws: Vec<f64> = conflict.conflicts[0]
        .answers
        .iter()
        .map(|c| c.yaw_rad)
        .collect();
    yaws.sort_by(f64::total_cmp);
    assert_eq!(yaws, vec![0.01, 0.2]);
    for bus in [asker, other, honest] {
        bus.close().await.unwrap();
    }
}

/// A port nobody listens on: bound, read, released.
fn dead_endpoint() -> String {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port");
    format!("tcp/127.0.0.1:{port}")
}

/// A session whose `connect` endpoint answers is linked; one whose endpoint is dead is
/// told apart, in both openings (async and blocking), after the grace and not long after.
#[test]
fn a_session_says_when_none_of_its_endpoints_answered() {
    use boresight_transport::zconfig::{Exposure, LINK_GRACE, open, open_wait, unlinked_connect};
    let runtime = tokio::runtime::Runtime::new().expect("runtime");
    runtime.block_on(async {
        let seed = open(ZenohSettings::loopback(vec![]).to_zenoh().unwrap())
            .await
            .expect("seed");
        let live = ZenohSettings::loopback(locators(&seed).await)
            .to_zenoh()
            .unwrap();
        let exposure = Exposure::of(&live, None);
        let linked = open(live).await.expect("linked session");
        assert!(unlinked_connect(&linked, &exposure).await.is_empty());

        let dead = dead_endpoint();
        let config = ZenohSettings::loopback(vec![dead.clone()])
            .to_zenoh()
            .unwrap();
        let exposure = Exposure::of(&config, None);
        let alone = open(config).await.expect("a peer opens without its peers");
        let started = Instant::now();
        assert_eq!(
            unlinked_connect(&alone, &exposure).await,
            vec![dead.clone()]
        );
        let waited = started.elapsed();
        assert!(waited >= LINK_GRACE, "gave up after {waited:?}");
        // Bounded: the grace plus polling and scheduling slack on a loaded machine.
        assert!(waited < LINK_GRACE * 5, "waited {waited:?}");

        // With nothing to connect to, nothing is awaited.
        let config = ZenohSettings::loopback(vec![]).to_zenoh().unwrap();
        let exposure = Exposure::of(&config, None);
        let lone = open(config).await.expect("a lone peer");
        let started = Instant::now();
        assert!(unlinked_connect(&lone, &exposure).await.is_empty());
        assert!(started.elapsed() < LINK_GRACE);
    });
    // The blocking opening returns a working session in both cases.
    let seed = open_wait(ZenohSettings::loopback(vec![]).to_zenoh().unwrap()).expect("seed");
    let to_seed = boresight_transport::zconfig::locators_wait(&seed);
    let linked = open_wait(ZenohSettings::loopback(to_seed).to_zenoh().unwrap()).expect("linked");
    assert!(linked.info().peers_zid().wait().next().is_some());
    let started = Instant::now();
    let alone = open_wait(
        ZenohSettings::loopback(vec![dead_endpoint()])
            .to_zenoh()
            .unwrap(),
    )
    .expect("alone");
    assert!(started.elapsed() >= LINK_GRACE);
    assert!(alone.info().peers_zid().wait().next().is_none());
}
