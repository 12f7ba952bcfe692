//! The experiments' built-in scenarios are their fixtures: every builder, with the
//! parameters the experiments call it with, equals the scenario read from its fixture
//! (`tests/fixtures/scenarios`, the flights the documented results are measured on, as
//! scenario files). Equal scenarios fly the same bytes.

use std::collections::BTreeSet;
use std::path::Path;

use swarm_sim::scenario::Scenario;

use crate::coverage::{FlightKind, flight_scenario};
use crate::{breakdown, paper};

const FIXTURES: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/scenarios");

/// Coverage campaigns and how many flights of each: campaign 1's are the CI campaign's 28
/// (tests/coverage.rs) and more, the others enough for every geometry several times.
const CAMPAIGNS: [(u64, u64); 3] = [(1, 28), (2, 21), (3, 21)];
/// Breakdown seeds: as the breakdown test and the experiment's first runs fly them.
const BREAKDOWN_SEEDS: std::ops::RangeInclusive<u64> = 1..=3;
/// The decoy shares the fixtures were dumped for (the curve's shares when the builders
/// became typed).
const BREAKDOWN_SHARES: [f64; 8] = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7];
/// The decoy windows of tests/breakdown.rs's start-dominating decoy, and its seeds.
const START_DECOY_S: [[f64; 2]; 3] = [[0.0, 8.0], [10.0, 18.0], [20.0, 26.0]];
const START_DECOY_SEEDS: [u64; 2] = [1, 3];

/// Every built-in scenario, named as its fixture.
fn built() -> Vec<(String, Scenario)> {
    let mut out = Vec::new();
    for (seed, flights) in CAMPAIGNS {
        for index in 0..flights {
            let (_, s) = flight_scenario(seed, index).expect("builds");
            out.push((
                format!("coverage-flight_scenario-seed{seed}-index{index:02}"),
                s,
            ));
        }
    }
    for share in BREAKDOWN_SHARES {
        for seed in BREAKDOWN_SEEDS {
            let s = breakdown::scenario(share, seed).expect("builds");
            out.push((format!("breakdown-scenario-share{share:.1}-seed{seed}"), s));
        }
    }
    for seed in START_DECOY_SEEDS {
        let s = breakdown::scenario_with_windows(&START_DECOY_S, seed).expect("builds");
        out.push((
            format!("breakdown-scenario_with_windows-0_8-10_18-20_26-seed{seed}"),
            s,
        ));
    }
    let table1 = paper::table1_flights().expect("builds");
    for (name, (_, s, _)) in ["abeam", "inbound"].into_iter().zip(table1) {
        out.push((format!("paper_scenario-table1-{name}"), s));
    }
    out.push((
        "paper_scenario-table2_3-cross".into(),
        paper::cross_flight().expect("builds"),
    ));
    out.push((
        "paper_scenario-fig9".into(),
        paper::fig9_flight().expect("builds"),
    ));
    out
}

fn fixture(name: &str) -> Scenario {
    let path = Path::new(FIXTURES).join(format!("{name}.toml"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path:?}: {e}"));
    Scenario::from_toml(&text).unwrap_or_else(|e| panic!("{path:?}: {e}"))
}

/// Whether two scenarios are the same: as TOML values (every serialised field), and as
/// Debug text (every field, f64s to the last bit and the sign of a zero).
fn same(a: &Scenario, b: &Scenario) -> bool {
    let value = |s: &Scenario| toml::Value::try_from(s).expect("serialises");
    value(a) == value(b) && format!("{a:?}") == format!("{b:?}")
}

#[test]
fn every_built_in_scenario_is_its_fixture() {
    let built = built();
    let names: BTreeSet<String> = built.iter().map(|(n, _)| n.clone()).collect();
    assert_eq!(names.len(), built.len(), "two scenarios share a name");
    let on_disk: BTreeSet<String> = std::fs::read_dir(FIXTURES)
        .expect("the fixtures")
        .map(|e| {
            let path = e.expect("an entry").path();
            let stem = path.file_stem().expect("a file name").to_string_lossy();
            stem.into_owned()
        })
        .collect();
    assert_eq!(
        names, on_disk,
        "a fixture without a builder, or the reverse"
    );
    for (name, scenario) in &built {
        let read = fixture(name);
        assert!(
            same(scenario, &read),
            "{name}: built\n{}\nfixture\n{}",
            scenario.to_toml().expect("writes"),
            read.to_toml().expect("writes")
        );
    }
    eprintln!("{} scenarios equal their fixtures", built.len());
}

#[test]
fn the_fixtures_fly_every_coverage_geometry_at_least_three_times() {
    let mut kinds = std::collections::BTreeMap::<FlightKind, usize>::new();
    for (seed, flights) in CAMPAIGNS {
        for index in 0..flights {
            *kinds
                .entry(flight_scenario(seed, index).expect("builds").0)
                .or_default() += 1;
        }
    }
    for kind in FlightKind::ALL {
        assert!(
            kinds.get(&kind).copied().unwrap_or(0) >= 3,
            "{kind:?}: {kinds:?}"
        );
    }
}

/// The comparison can fail: one field changed by its last bit, or a zero's sign, and the
/// scenarios differ.
#[test]
fn a_changed_field_is_told_apart() {
    let (_, flight) = flight_scenario(1, 0).expect("builds");
    assert!(same(&flight, &flight.clone()));
    let mut latency = flight.clone();
    let pod = latency.vehicles[1].pod.as_mut().expect("the UAV's pod");
    pod.tracker.latency_s = f64::from_bits(pod.tracker.latency_s.to_bits() + 1);
    assert!(!same(&flight, &latency));
    let mut wind = flight.clone();
    wind.wind_ned_mps[2] = -0.0;
    assert!(!same(&flight, &wind));
    let mut windows = breakdown::scenario(0.3, 1).expect("builds");
    let pod = windows.vehicles[1].pod.as_mut().expect("the UAV's pod");
    pod.tracker.wrong_lock_windows_s.pop();
    assert!(!same(
        &breakdown::scenario(0.3, 1).expect("builds"),
        &windows
    ));
}
