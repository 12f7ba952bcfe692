//! Bad scenario values are errors that name the field, never panics.

mod common;

use swarm_sim::{Scenario, SimError};

fn field_of(text: &str) -> String {
    match Scenario::from_toml(text) {
        Err(SimError::Invalid { field, .. }) => field,
        Err(other) => format!("other: {other}"),
        Ok(_) => "accepted".into(),
    }
}

#[test]
fn each_bad_value_names_its_field() {
    let good = common::noise_free_uav(
        r#"{ type = "level_pass", start_m = [-1000.0, 100.0, 200.0], course_deg = 0.0, speed_mps = 25.0 }"#,
        [1.0, 0.5, 0.2],
    );
    assert_eq!(
        field_of(&common::scenario(10.0, [0.0; 3], &good)),
        "accepted"
    );
    let cases = [
        (
            "speed_mps = 25.0",
            "speed_mps = -3.0",
            "vehicle[1].trajectory.speed_mps",
        ),
        (
            "focal_length_m = 0.025",
            "focal_length_m = 0.0",
            "vehicle[1].pod.camera.focal_length_m",
        ),
        (
            "target = \"car-1\"",
            "target = \"nobody\"",
            "vehicle[1].pod.tracker.target",
        ),
        (
            "[[1.0, 1000.0]]",
            "[[5.0, 1.0]]",
            "vehicle[1].pod.tracker.windows_s[0]",
        ),
        (
            "attitude = { rate_hz = 50.0 }",
            "attitude = { rate_hz = 0.0 }",
            "vehicle[1].attitude.rate_hz",
        ),
    ];
    for (from, to, field) in cases {
        let uav = good.replace(from, to);
        assert_ne!(uav, good, "test case {from} did not apply");
        assert_eq!(field_of(&common::scenario(10.0, [0.0; 3], &uav)), field);
    }
    assert_eq!(
        field_of(&common::scenario(-1.0, [0.0; 3], &good)),
        "duration_s"
    );
    let bad_id =
        common::scenario(10.0, [0.0; 3], &good).replace("id = \"uav-1\"", "id = \"UAV 1\"");
    assert_eq!(field_of(&bad_id), "vehicle[1].id");
}

#[test]
fn misspelt_keys_and_garbage_are_parse_errors() {
    let uav = common::noise_free_uav(
        r#"{ type = "level_pass", start_m = [-1000.0, 100.0, 200.0], course_deg = 0.0, speed_mps = 25.0 }"#,
        [1.0, 0.5, 0.2],
    )
    .replace("speed_mps", "speed_mph");
    let err =
        Scenario::from_toml(&common::scenario(10.0, [0.0; 3], &uav)).expect_err("typo accepted");
    assert!(
        matches!(err, SimError::Parse(_)) && err.to_string().contains("speed"),
        "{err}"
    );
    assert!(matches!(
        Scenario::from_toml("duration_s = ["),
        Err(SimError::Parse(_))
    ));
}
