//! Generated swarms: a deterministic scenario of any size in the style of the demo
//! (`scenarios/swarm-demo.toml`), for fleet-scale runs (`swarm-sim generate`).
//!
//! The swarm is laid out in *cells* of at most six UAVs on a square grid
//! [`CELL_SPACING_M`] apart, centred on the origin. The ground units are spread over the
//! cells (at most [`MAX_GROUND_PER_CELL`] each) and drive small loops within ~350 m of
//! their cell's centre. Each UAV flies laps of a regular octagon around its cell's centre
//! — rotary UAVs on an inner ring (1.0–1.3 km, 120–200 m up), fixed-wing on an outer one
//! (1.6–2.1 km, 290–410 m up), each at its own height — and tracks its own cell's ground
//! units and peer UAVs on a schedule that switches target every ~25 s.
//!
//! Why this geometry calibrates every UAV (checked by `tests/generate.rs`):
//! - every UAV of a cell flies its lap in the same time, the same way round, starting at
//!   bearings ~60° apart, so peers keep their spacing and never pass closer than ~0.9 km;
//!   ground units stay ≥ ~0.6 km from every UAV. Metre-level GNSS errors are then
//!   ≤ ~0.05° of angle, as in the demo;
//! - a lap takes 480–540 s, so each octagon leg lasts ~60–68 s: every UAV turns (45°,
//!   banked) within any ~70 s, and its targets lie in different directions; the line of
//!   sight therefore spreads in the body frame on every axis, roll included;
//! - peers are at most ~330 m above or below each other and ≥ ~0.9 km away, so no
//!   target leaves the gimbal's default tilt range (−120° to +30°).
//!
//! Every number drawn (pod installation error, lever arm, noise, phases, geometry) comes
//! from a ChaCha stream keyed by (seed, vehicle or cell, purpose), so the same options
//! give the same scenario, and the TOML ([`Scenario::to_toml`]) is byte-identical.

use std::f64::consts::TAU;

use rand::Rng;
use rand_chacha::ChaCha20Rng;

use crate::SimError;
use crate::scenario::{
    AttitudeSpec, CameraSpec, DEFAULT_START_UNIX_NS, GimbalSpec, GnssMode, GnssSpec, Origin,
    PodSpec, Scenario, ScheduleEntry, TrackStamp, TrackerSpec, TrajectorySpec, VehicleKind,
    VehicleSpec, YawSource,
};
use crate::sim::rng_for;

/// Distance between neighbouring cell centres, m. A cell's UAVs stay within ~2.1 km of
/// its centre, so neighbouring cells keep ≥ ~1.8 km apart.
pub const CELL_SPACING_M: f64 = 6000.0;
/// Most UAVs in one cell (as in the demo).
pub const MAX_UAVS_PER_CELL: usize = 6;
/// Most ground units in one cell: more would crowd its centre.
pub const MAX_GROUND_PER_CELL: usize = 4;
/// Largest swarm `generate` accepts (ids stay short; the grid stays within ~±600 km).
pub const MAX_UAVS: usize = 100_000;
/// Longest flight `generate` accepts, s (one day).
pub const MAX_DURATION_S: f64 = 86_400.0;

/// Sides of every UAV's lap polygon: 45° turns, legs of ~1 min.
const LAP_SIDES: usize = 8;
/// Sides of a ground unit's loop.
const GROUND_SIDES: usize = 4;
/// Nominal length of one schedule entry, s.
const ENTRY_S: f64 = 25.0;

/// What to generate.
#[derive(Clone, Debug, PartialEq)]
pub struct GenerateOptions {
    /// Number of UAVs (each with a pod), ≥ 1.
    pub uavs: usize,
    /// Number of ground units (cooperative targets with GNSS).
    pub ground: usize,
    /// Simulated duration, s (> 0).
    pub duration_s: f64,
    /// Seed of every random draw.
    pub seed: u64,
}

impl Default for GenerateOptions {
    /// The demo's size: 6 UAVs, 2 ground units, 75 s, seed 1.
    fn default() -> Self {
        Self {
            uavs: 6,
            ground: 2,
            duration_s: 75.0,
            seed: 1,
        }
    }
}

/// Why options cannot be generated.
#[derive(Debug, thiserror::Error)]
pub enum GenerateError {
    /// An option is out of range.
    #[error("--{option}: {reason}")]
    Invalid {
        /// The option's name, as on the command line (`uavs`, `ground`, `duration-s`).
        option: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// The generated scenario does not validate (a bug in the generator).
    #[error("generated scenario is invalid: {0}")]
    Scenario(#[from] SimError),
}

fn invalid(option: &'static str, reason: String) -> GenerateError {
    GenerateError::Invalid { option, reason }
}

impl GenerateOptions {
    /// Number of cells: enough for at most [`MAX_UAVS_PER_CELL`] UAVs each.
    pub fn cells(&self) -> usize {
        self.uavs.div_ceil(MAX_UAVS_PER_CELL)
    }

    /// Checks every option, naming the bad one.
    pub fn validate(&self) -> Result<(), GenerateError> {
        if self.uavs == 0 {
            return Err(invalid("uavs", "must be >= 1".into()));
        }
        if self.uavs > MAX_UAVS {
            return Err(invalid("uavs", format!("must be <= {MAX_UAVS}")));
        }
        if !self.duration_s.is_finite() || self.duration_s <= 0.0 {
            return Err(invalid(
                "duration-s",
                format!("must be a number > 0 (got {})", self.duration_s),
            ));
        }
        if self.duration_s > MAX_DURATION_S {
            return Err(invalid(
                "duration-s",
                format!("must be <= {MAX_DURATION_S} s"),
            ));
        }
        let most = MAX_GROUND_PER_CELL * self.cells();
        if self.ground > most {
            return Err(invalid(
                "ground",
                format!(
                    "at most {MAX_GROUND_PER_CELL} per cell of up to {MAX_UAVS_PER_CELL} UAVs: \
                     {most} for {} UAVs",
                    self.uavs
                ),
            ));
        }
        if self.uavs == 1 && self.ground == 0 {
            return Err(invalid(
                "ground",
                "a lone UAV needs a ground unit to track (>= 1)".into(),
            ));
        }
        Ok(())
    }
}

/// Rounds to `step` (for readable files; the scenario holds the rounded value).
fn round_to(x: f64, step: f64) -> f64 {
    let r = (x / step).round() * step;
    // Printing (x/step).round()*step can give 0.30000000000000004; dividing by the
    // reciprocal's integer keeps the shortest decimal.
    let inv = (1.0 / step).round();
    if inv >= 1.0 {
        (r * inv).round() / inv
    } else {
        r
    }
}

fn uniform(rng: &mut ChaCha20Rng, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.random::<f64>()
}

/// A cell: its centre and what its vehicles share.
struct Cell {
    /// Position in the grid, row by row.
    index: usize,
    centre_m: [f64; 2],
    /// Time of one lap, the same for every UAV of the cell, s.
    lap_s: f64,
    /// Bearing of the first UAV's starting slot, rad.
    phase_rad: f64,
    /// +1: laps clockwise seen from above (bearings grow); −1: counter-clockwise.
    sense: f64,
    /// Indices (into the UAV list) of its UAVs, and of its ground units.
    uavs: Vec<usize>,
    ground: Vec<usize>,
}

fn layout(opts: &GenerateOptions) -> Vec<Cell> {
    let n_cells = opts.cells();
    let columns = (1..=n_cells).find(|c| c * c >= n_cells).unwrap_or(1);
    let rows = n_cells.div_ceil(columns);
    let mut cells: Vec<Cell> = (0..n_cells)
        .map(|c| {
            let mut rng = rng_for(opts.seed, &format!("cell-{c}"), "generate");
            let (row, col) = (c / columns, c % columns);
            Cell {
                index: c,
                centre_m: [
                    (row as f64 - (rows - 1) as f64 / 2.0) * CELL_SPACING_M,
                    (col as f64 - (columns - 1) as f64 / 2.0) * CELL_SPACING_M,
                ],
                lap_s: round_to(uniform(&mut rng, 480.0, 540.0), 1.0),
                phase_rad: uniform(&mut rng, 0.0, TAU),
                sense: if rng.random::<bool>() { 1.0 } else { -1.0 },
                uavs: Vec::new(),
                ground: Vec::new(),
            }
        })
        .collect();
    // Balanced contiguous blocks: uav-1.. in cell 0, and so on.
    for i in 0..opts.uavs {
        cells[i * n_cells / opts.uavs].uavs.push(i);
    }
    for g in 0..opts.ground {
        cells[g * n_cells / opts.ground].ground.push(g);
    }
    cells
}

/// Waypoints of laps of a regular polygon (circumradius `radius_m` around `centre_m`),
/// starting on the edge at bearing ≈ `start_bearing_rad` and long enough for `length_m`.
/// `into_edge` (0..1) is how far along its first edge the vehicle starts; `sense` +1 is
/// clockwise seen from above.
#[allow(clippy::too_many_arguments)]
fn polygon_laps(
    centre_m: [f64; 2],
    radius_m: f64,
    sides: usize,
    start_bearing_rad: f64,
    into_edge: f64,
    sense: f64,
    up_m: f64,
    length_m: f64,
) -> Vec<[f64; 3]> {
    let step = TAU / sides as f64;
    let vertex = |i: usize| {
        let b = start_bearing_rad + sense * (i as f64 - into_edge) * step;
        [
            round_to(centre_m[0] + radius_m * b.cos(), 0.1),
            round_to(centre_m[1] + radius_m * b.sin(), 0.1),
            up_m,
        ]
    };
    let (a, b) = (vertex(0), vertex(1));
    let start = [
        round_to(a[0] + into_edge * (b[0] - a[0]), 0.1),
        round_to(a[1] + into_edge * (b[1] - a[1]), 0.1),
        up_m,
    ];
    let side_m = 2.0 * radius_m * (step / 2.0).sin();
    let mut points = vec![start];
    let mut flown = (1.0 - into_edge) * side_m;
    let mut i = 1;
    loop {
        points.push(vertex(i));
        if flown >= length_m {
            break;
        }
        flown += side_m;
        i += 1;
    }
    points
}

fn ground_unit(opts: &GenerateOptions, cell: &Cell, g: usize, slot: usize) -> VehicleSpec {
    let id = format!("ugv-{}", g + 1);
    let mut rng = rng_for(opts.seed, &id, "generate");
    let n = cell.ground.len().max(1) as f64;
    // Spread the cell's ground units on a 220 m ring, each driving its own small square.
    let bearing = cell.phase_rad + TAU * (slot as f64 + 0.5) / n + uniform(&mut rng, -0.2, 0.2);
    let ring_m = 220.0;
    let centre = [
        cell.centre_m[0] + ring_m * bearing.cos(),
        cell.centre_m[1] + ring_m * bearing.sin(),
    ];
    let side_m = uniform(&mut rng, 120.0, 200.0);
    let speed_mps = round_to(uniform(&mut rng, 3.0, 7.0), 0.1);
    let sense = if rng.random::<bool>() { 1.0 } else { -1.0 };
    let points = polygon_laps(
        centre,
        side_m / std::f64::consts::SQRT_2,
        GROUND_SIDES,
        uniform(&mut rng, 0.0, TAU),
        round_to(uniform(&mut rng, 0.2, 0.8), 0.01),
        sense,
        0.0,
        speed_mps * (opts.duration_s + 30.0),
    );
    let rate_hz = if rng.random::<bool>() { 2.0 } else { 5.0 };
    VehicleSpec {
        id,
        kind: VehicleKind::Ground,
        angle_of_attack_deg: 0.0,
        sideslip_per_bank: 0.0,
        trajectory: TrajectorySpec::Waypoints {
            points_m: points,
            speed_mps,
            turn_radius_m: round_to(uniform(&mut rng, 10.0, 20.0), 1.0),
        },
        gnss: Some(GnssSpec {
            mode: GnssMode::Moving,
            rate_hz,
            phase_s: round_to(uniform(&mut rng, 0.0, 1.0 / rate_hz), 0.001),
            sigma_m: 0.3,
            tau_s: 30.0,
            white_sigma_m: 0.1,
            vertical_scale: 1.0,
            spoof: None,
        }),
        attitude: None,
        pod: None,
    }
}

/// The schedule of one UAV: about one entry per [`ENTRY_S`], at least two, 2 s apart,
/// alternating between ground units and peers where the cell has both, never the same
/// target twice in a row when there is a choice.
fn schedule(
    opts: &GenerateOptions,
    rng: &mut ChaCha20Rng,
    ground: &[String],
    peers: &[String],
) -> Vec<ScheduleEntry> {
    let t = opts.duration_s;
    let entries = ((t / ENTRY_S).round() as usize).max(2);
    let first_s = round_to((0.1 * t).min(1.0), 0.01);
    let gap_s = round_to((0.05 * t).min(2.0), 0.01);
    let length_s =
        ((t - first_s - (entries - 1) as f64 * gap_s) / entries as f64 * 100.0).floor() / 100.0;
    let mut ground_turn = !ground.is_empty() && (peers.is_empty() || rng.random::<bool>());
    let mut previous: Option<&String> = None;
    let mut out = Vec::with_capacity(entries);
    for k in 0..entries {
        let pool = if ground_turn { ground } else { peers };
        let choices: Vec<&String> = pool.iter().filter(|c| Some(*c) != previous).collect();
        let pick = if choices.is_empty() {
            &pool[0]
        } else {
            choices[rng.random_range(0..choices.len())]
        };
        let from_s = round_to(first_s + k as f64 * (length_s + gap_s), 0.01);
        out.push(ScheduleEntry {
            target: pick.clone(),
            from_s,
            to_s: round_to(from_s + length_s, 0.01),
        });
        previous = Some(pick);
        if !ground.is_empty() && !peers.is_empty() {
            ground_turn = !ground_turn;
        }
    }
    out
}

fn uav(opts: &GenerateOptions, cell: &Cell, i: usize, slot: usize) -> VehicleSpec {
    let id = format!("uav-{}", i + 1);
    let mut rng = rng_for(opts.seed, &id, "generate");
    let n = cell.uavs.len();
    // Kinds alternate within a cell, and the pattern shifts from cell to cell.
    let fixed_wing = (slot + cell.index).is_multiple_of(2);
    // Rank among the cell's UAVs of the same kind: each gets its own height band.
    let rank = slot / 2;
    let (radius_m, up_m, turn_radius_m) = if fixed_wing {
        (
            uniform(&mut rng, 1600.0, 2100.0),
            300.0 + 50.0 * rank as f64 + uniform(&mut rng, -10.0, 10.0),
            uniform(&mut rng, 150.0, 220.0),
        )
    } else {
        (
            uniform(&mut rng, 1000.0, 1300.0),
            130.0 + 35.0 * rank as f64 + uniform(&mut rng, -10.0, 10.0),
            uniform(&mut rng, 40.0, 80.0),
        )
    };
    let step = TAU / LAP_SIDES as f64;
    let perimeter_m = LAP_SIDES as f64 * 2.0 * radius_m * (step / 2.0).sin();
    // Same lap time for the whole cell: peers keep their bearing spacing.
    let speed_mps = round_to(perimeter_m / cell.lap_s, 0.01);
    let bearing = cell.phase_rad + TAU * slot as f64 / n as f64 + uniform(&mut rng, -0.1, 0.1);
    let points = polygon_laps(
        cell.centre_m,
        radius_m,
        LAP_SIDES,
        bearing,
        round_to(uniform(&mut rng, 0.2, 0.8), 0.01),
        cell.sense,
        round_to(up_m, 1.0),
        speed_mps * (opts.duration_s + 30.0),
    );
    let ground: Vec<String> = cell
        .ground
        .iter()
        .map(|g| format!("ugv-{}", g + 1))
        .collect();
    let peers: Vec<String> = cell
        .uavs
        .iter()
        .filter(|&&k| k != i)
        .map(|k| format!("uav-{}", k + 1))
        .collect();
    // 50 Hz for every kind: a common autopilot rate, and each sample costs a full truth
    // evaluation (a fleet of 1000 is simulated in real time).
    let attitude_hz = 50.0;
    let frame_rate_hz = if rng.random::<bool>() { 30.0 } else { 60.0 };
    let mount_deg = [
        round_to(uniform(&mut rng, -3.0, 3.0), 0.01),
        round_to(uniform(&mut rng, -3.0, 3.0), 0.01),
        round_to(uniform(&mut rng, -1.0, 1.0), 0.01),
    ];
    let lever_arm_m = if fixed_wing {
        [
            round_to(uniform(&mut rng, 0.5, 1.2), 0.01),
            round_to(uniform(&mut rng, -0.1, 0.1), 0.01),
            round_to(uniform(&mut rng, 0.1, 0.3), 0.01),
        ]
    } else {
        [
            round_to(uniform(&mut rng, 0.05, 0.25), 0.01),
            round_to(uniform(&mut rng, -0.1, 0.1), 0.01),
            round_to(uniform(&mut rng, 0.15, 0.3), 0.01),
        ]
    };
    VehicleSpec {
        kind: if fixed_wing {
            VehicleKind::FixedWing
        } else {
            VehicleKind::Rotary
        },
        angle_of_attack_deg: if fixed_wing {
            round_to(uniform(&mut rng, 1.5, 2.5), 0.1)
        } else {
            0.0
        },
        sideslip_per_bank: 0.0,
        trajectory: TrajectorySpec::Waypoints {
            points_m: points,
            speed_mps,
            turn_radius_m: round_to(turn_radius_m, 1.0),
        },
        attitude: Some(AttitudeSpec {
            rate_hz: attitude_hz,
            phase_s: round_to(uniform(&mut rng, 0.0, 1.0 / attitude_hz), 0.001),
            noise_deg: round_to(uniform(&mut rng, 0.015, 0.025), 0.001),
            bias_deg: [0.0; 3],
            yaw_source: YawSource::Heading,
            delay_s: 0.0,
        }),
        gnss: Some(GnssSpec {
            mode: GnssMode::Moving,
            rate_hz: 5.0,
            phase_s: round_to(uniform(&mut rng, 0.0, 0.2), 0.001),
            sigma_m: round_to(uniform(&mut rng, 0.4, 0.6), 0.01),
            tau_s: 60.0,
            white_sigma_m: 0.15,
            vertical_scale: 1.0,
            spoof: None,
        }),
        pod: Some(PodSpec {
            mount_deg,
            lever_arm_m,
            reported_lever_arm_m: None,
            camera: CameraSpec {
                focal_length_m: 0.025,
                pixel_pitch_m: [2.9e-6, 2.9e-6],
                resolution_px: [1920, 1080],
                principal_point_px: None,
                reported_focal_length_m: None,
                reported_principal_point_px: None,
                frame_rate_hz,
                phase_s: round_to(uniform(&mut rng, 0.0, 1.0 / frame_rate_hz), 0.001),
            },
            gimbal: GimbalSpec {
                rate_hz: 100.0,
                phase_s: 0.0,
                noise_deg: round_to(uniform(&mut rng, 0.008, 0.012), 0.001),
                yaw_limits_deg: [-180.0, 180.0],
                pitch_limits_deg: [-120.0, 30.0],
                servo_bandwidth_hz: 2.0,
                servo_damping: 0.8,
                max_rate_dps: 90.0,
                delay_s: 0.0,
            },
            tracker: TrackerSpec {
                target: None,
                windows_s: Vec::new(),
                schedule: schedule(opts, &mut rng, &ground, &peers),
                pixel_noise_px: round_to(uniform(&mut rng, 0.8, 1.5), 0.1),
                latency_s: round_to(uniform(&mut rng, 0.03, 0.06), 0.01),
                stamp: TrackStamp::Exposure,
                dropout_rate_hz: round_to(uniform(&mut rng, 0.02, 0.03), 0.005),
                dropout_duration_s: 0.5,
                wrong_lock_rate_hz: round_to(uniform(&mut rng, 0.01, 0.02), 0.005),
                wrong_lock_duration_s: 0.5,
                wrong_lock_offset_px: [60.0, 35.0],
                decoy_offset_m: None,
                aim_wander_px: [0.0, 0.0],
                aim_wander_period_s: 20.0,
                wrong_lock_windows_s: Vec::new(),
            },
        }),
        id,
    }
}

/// A swarm of `opts.uavs` UAVs and `opts.ground` ground units (validated): ground units
/// first (`ugv-1`…), then UAVs (`uav-1`…, cell by cell).
pub fn generate(opts: &GenerateOptions) -> Result<Scenario, GenerateError> {
    opts.validate()?;
    let cells = layout(opts);
    let mut wind_rng = rng_for(opts.seed, "swarm", "wind");
    let wind_speed = uniform(&mut wind_rng, 0.0, 3.0);
    let wind_toward = uniform(&mut wind_rng, 0.0, TAU);
    let mut vehicles = Vec::with_capacity(opts.uavs + opts.ground);
    for cell in &cells {
        for (slot, &g) in cell.ground.iter().enumerate() {
            vehicles.push(ground_unit(opts, cell, g, slot));
        }
    }
    // Cells hold contiguous, increasing blocks of indices, so ids come out in order.
    for cell in &cells {
        for (slot, &i) in cell.uavs.iter().enumerate() {
            vehicles.push(uav(opts, cell, i, slot));
        }
    }
    let scenario = Scenario {
        name: format!(
            "generated: {} UAVs, {} ground units, {} s, seed {}",
            opts.uavs, opts.ground, opts.duration_s, opts.seed
        ),
        duration_s: opts.duration_s,
        start_unix_ns: DEFAULT_START_UNIX_NS,
        origin: Origin {
            lat_deg: 31.46,
            lon_deg: 104.68,
            alt_m: 520.0,
        },
        wind_ned_mps: [
            round_to(wind_speed * wind_toward.cos(), 0.01),
            round_to(wind_speed * wind_toward.sin(), 0.01),
            0.0,
        ],
        tick_s: 0.001,
        vehicles,
    };
    scenario.validate()?;
    Ok(scenario)
}

/// [`generate`], written as TOML with a header saying how it was made.
pub fn generate_toml(opts: &GenerateOptions) -> Result<String, GenerateError> {
    let scenario = generate(opts)?;
    let header = format!(
        "# Generated by `swarm-sim generate --uavs {} --ground {} --duration-s {} --seed {}`\n\
         # ({} cells of up to {MAX_UAVS_PER_CELL} UAVs, {CELL_SPACING_M} m apart; see docs/SIMULATOR.md).\n",
        opts.uavs,
        opts.ground,
        opts.duration_s,
        opts.seed,
        opts.cells()
    );
    Ok(header + &scenario.to_toml()?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rounding_gives_short_decimals() {
        assert_eq!(format!("{}", round_to(0.1 + 0.2, 0.1)), "0.3");
        assert_eq!(round_to(1234.56, 1.0), 1235.0);
        assert_eq!(format!("{}", round_to(0.0251, 0.001)), "0.025");
    }

    #[test]
    fn cells_hold_at_most_six_uavs_and_four_ground_units() {
        for (uavs, ground) in [(1, 1), (6, 2), (7, 0), (13, 5), (1000, 334), (3000, 2000)] {
            let opts = GenerateOptions {
                uavs,
                ground,
                ..GenerateOptions::default()
            };
            let cells = layout(&opts);
            assert_eq!(cells.iter().map(|c| c.uavs.len()).sum::<usize>(), uavs);
            assert_eq!(cells.iter().map(|c| c.ground.len()).sum::<usize>(), ground);
            for c in &cells {
                assert!((1..=MAX_UAVS_PER_CELL).contains(&c.uavs.len()), "{uavs}");
                assert!(c.ground.len() <= MAX_GROUND_PER_CELL, "{uavs} {ground}");
                if uavs > 1 {
                    assert!(c.uavs.len() >= 2, "a UAV alone in its cell: {uavs}");
                }
            }
        }
    }
}
