//! Malformed queries to the `/tf_static` cache (the one thing boresight's ROS 2 side
//! serves, through zenoh-ext's queryable) do not disturb it: a late subscriber still
//! gets the calibration afterwards.

use std::time::Duration;

use boresight_ros2::tf::VehicleMount;
use boresight_ros2::{Ros2Config, Ros2Publisher, TfOutcome};
use boresight_schemas::VehicleId;
use nalgebra::{UnitQuaternion, Vector3};
use zenoh_ext::{AdvancedSubscriberBuilderExt, HistoryConfig};

fn loopback(connect: Option<&str>) -> zenoh::Config {
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", "\"peer\"").unwrap();
    c.insert_json5("listen/endpoints", "[\"tcp/127.0.0.1:0\"]")
        .unwrap();
    c.insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    if let Some(l) = connect {
        c.insert_json5("connect/endpoints", &format!("[\"{l}\"]"))
            .unwrap();
    }
    c
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_cache_queries_leave_the_history_served() {
    let t = Duration::from_secs(10);
    let session = tokio::time::timeout(t, zenoh::open(loopback(None)))
        .await
        .unwrap()
        .unwrap();
    let locator = session.info().locators().await[0].to_string();
    let mut ros2 = Ros2Publisher::new(
        &session,
        Ros2Config::from(&boresight_ros2::Ros2Settings::default()),
    )
    .await
    .unwrap();
    let mount = VehicleMount {
        vehicle: VehicleId::new("uav-7").unwrap(),
        pod_from_body: UnitQuaternion::from_euler_angles(0.01, 0.02, 0.03),
        lever_arm_body_m: Vector3::zeros(),
        stamp_gnss_ns: 1_704_067_218_000_000_000,
    };
    assert_eq!(ros2.publish_tf(&[mount]).await.unwrap(), TfOutcome::Sent(1));
    let key = ros2.tf_static_keys().0.to_owned();

    let other = tokio::time::timeout(t, zenoh::open(loopback(Some(&locator))))
        .await
        .unwrap()
        .unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    for params in [
        "_sn=zz..",
        "_sn=..",
        "_max=-3",
        "_max=99999999999",
        "_time=[garbage]",
        "_sn=5..1;_max=0",
    ] {
        let selector = format!("{key}/@adv/**?{params}");
        let replies = other
            .get(selector.as_str())
            .timeout(Duration::from_secs(2))
            .await
            .unwrap();
        while let Ok(Ok(_)) =
            tokio::time::timeout(Duration::from_secs(3), replies.recv_async()).await
        {}
    }
    let sub = other
        .declare_subscriber(key.as_str())
        .history(
            HistoryConfig::default()
                .detect_late_publishers()
                .max_samples(1),
        )
        .await
        .unwrap();
    let sample = tokio::time::timeout(t, sub.recv_async())
        .await
        .expect("history in time")
        .unwrap();
    assert_eq!(sample.key_expr().as_str(), key);
    assert_eq!(sample.attachment().map(|a| a.len()), Some(33));
    drop(sub);
    other.close().await.unwrap();
    drop(ros2);
    session.close().await.unwrap();
}
