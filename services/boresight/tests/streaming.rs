//! The one-pass calibration of every vehicle ([`boresight_engine::streaming`]) against the
//! batch one (`calibrate_messages` on the whole message list, vehicle by vehicle): the
//! reports must be identical, not close, on simulated flights — in time order (streamed),
//! with the streams disordered (the second reading), and with a misfit (the diagnosis);
//! and with the aligned frames spilled to a file in tiny blocks and solved one vehicle at
//! a time (the bounded-memory path `calibrate` takes), identical again (but for the
//! observations, which a report solved from the spill does not carry: only their count).

use std::collections::BTreeSet;

use boresight_engine::calibrate::{CalibrationConfig, calibrate_messages};
use boresight_engine::spill::{MemorySpill, Spill, SpillError};
use boresight_engine::streaming::{
    FullPassReason, LogCalibration, LogError, Selection, StreamConfig, calibrate_log,
    calibrate_log_each,
};
use boresight_engine::wahba::Prior;
use boresight_schemas::fate::Stream;
use boresight_schemas::{Message, VehicleId};

fn flight(rel: &str, seed: u64) -> Vec<Message> {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../");
    let text = std::fs::read_to_string(format!("{path}{rel}")).expect("scenario");
    let scenario = swarm_sim::Scenario::from_toml(&text).expect("scenario parses");
    swarm_sim::simulate(&scenario, seed)
        .expect("simulates")
        .messages
}

fn streamed(messages: &[Message], selection: Selection) -> Vec<LogCalibration> {
    let config = CalibrationConfig::default();
    calibrate_log(
        selection,
        &config,
        StreamConfig::default(),
        &Prior::default(),
        |sink| {
            messages.iter().for_each(sink);
            Ok::<(), ()>(())
        },
    )
    .expect("reads")
}

fn with_tracks(messages: &[Message]) -> BTreeSet<VehicleId> {
    messages
        .iter()
        .filter_map(|m| match m {
            Message::Track(t) => Some(t.vehicle.clone()),
            _ => None,
        })
        .collect()
}

/// Every vehicle's streamed result equals its batch result; returns the results.
fn assert_equals_batch(messages: &[Message]) -> Vec<LogCalibration> {
    let results = streamed(messages, Selection::All);
    let vehicles: Vec<VehicleId> = results.iter().map(|r| r.vehicle.clone()).collect();
    assert_eq!(
        vehicles,
        with_tracks(messages).into_iter().collect::<Vec<_>>(),
        "--all is every vehicle with tracks, in id order"
    );
    for r in &results {
        let batch = calibrate_messages(
            messages,
            &r.vehicle,
            &CalibrationConfig::default(),
            &Prior::default(),
        );
        assert_eq!(
            r.result, batch,
            "{}: streamed differs from batch",
            r.vehicle
        );
    }
    results
}

#[test]
fn the_swarm_demo_streams_to_the_batch_answer_for_every_vehicle() {
    let messages = flight("swarm-sim/scenarios/swarm-demo.toml", 3);
    let results = assert_equals_batch(&messages);
    assert!(results.len() >= 6, "{} vehicles", results.len());
    // In time order nothing needs the second reading, and every vehicle calibrates.
    for r in &results {
        assert_eq!(r.full_pass, None, "{}", r.vehicle);
        let report = r.result.as_ref().expect("calibrates");
        assert!(report.used() > 500, "{}: {} used", r.vehicle, report.used());
    }
    // A selection answers just those, identically.
    let pick: BTreeSet<VehicleId> = results.iter().take(2).map(|r| r.vehicle.clone()).collect();
    let picked = streamed(&messages, Selection::Only(pick.clone()));
    assert_eq!(picked.len(), 2);
    for p in &picked {
        let all = results
            .iter()
            .find(|r| r.vehicle == p.vehicle)
            .expect("in --all");
        assert_eq!(p.result, all.result);
    }
}

#[test]
fn a_disordered_log_is_read_again_and_still_gives_the_batch_answer() {
    let mut messages = flight("swarm-sim/scenarios/level-pass.toml", 5);
    // Swap two attitude samples a second apart: the attitude stream goes back in time.
    let attitude: Vec<usize> = messages
        .iter()
        .enumerate()
        .filter(|(_, m)| matches!(m, Message::Attitude(_)))
        .map(|(i, _)| i)
        .collect();
    let (a, b) = (attitude[1000], attitude[1050]);
    messages.swap(a, b);
    let results = assert_equals_batch(&messages);
    assert!(
        results
            .iter()
            .any(|r| r.full_pass == Some(FullPassReason::StreamOutOfOrder(Stream::Attitude))),
        "{:?}",
        results.iter().map(|r| &r.full_pass).collect::<Vec<_>>()
    );
}

#[test]
fn a_misfit_gets_the_diagnosis_exactly_as_in_the_batch() {
    // The autopilot reports the GNSS course as yaw: residuals far above the noise.
    let messages = flight("swarm-sim/scenarios/approach-orbit-course.toml", 1);
    let results = assert_equals_batch(&messages);
    let diagnosed: Vec<&LogCalibration> = results
        .iter()
        .filter(|r| r.full_pass == Some(FullPassReason::Misfit))
        .collect();
    assert!(!diagnosed.is_empty(), "no vehicle was diagnosed");
    for r in diagnosed {
        assert!(
            r.result.as_ref().is_ok_and(|rep| rep.diagnosis.is_some()),
            "{}",
            r.vehicle
        );
    }
}

#[test]
fn a_vehicle_without_tracks_is_answered_no_tracks() {
    let messages = flight("swarm-sim/scenarios/level-pass.toml", 5);
    let ghost = VehicleId::new("ghost-9").expect("id");
    let results = streamed(&messages, Selection::Only([ghost.clone()].into()));
    assert_eq!(results.len(), 1);
    assert_eq!(
        results[0].result,
        calibrate_messages(
            &messages,
            &ghost,
            &CalibrationConfig::default(),
            &Prior::default()
        )
    );
    assert!(results[0].result.is_err());
}

/// The results with the frames spilled to `spill` in blocks of `spill_frames`, at most
/// `solve_frames` in the final solves at once.
fn spilled(
    messages: &[Message],
    spill: Box<dyn Spill>,
    spill_frames: usize,
    solve_frames: usize,
) -> Result<Vec<LogCalibration>, LogError<()>> {
    let stream = StreamConfig {
        spill_frames,
        solve_frames,
        ..StreamConfig::default()
    };
    let mut out = Vec::new();
    calibrate_log_each(
        Selection::All,
        &CalibrationConfig::default(),
        stream,
        &Prior::default(),
        Some(spill),
        |sink| {
            messages.iter().for_each(sink);
            Ok(())
        },
        |r| out.push(r),
    )?;
    Ok(out)
}

fn assert_same(spilled: &[LogCalibration], in_memory: &[LogCalibration], what: &str) {
    assert_eq!(spilled.len(), in_memory.len(), "{what}: vehicle count");
    for (s, m) in spilled.iter().zip(in_memory) {
        assert_eq!(s.vehicle, m.vehicle, "{what}: id order");
        // A report solved from the spill carries the count of its observations, not
        // the observations (its solve read them back pass by pass); a second reading's
        // report, made in memory, carries them.
        let mut expected = m.result.clone();
        if s.full_pass.is_none()
            && let Ok(report) = &mut expected
        {
            assert_eq!(report.used, report.observations.len(), "{what}: in memory");
            report.observations.clear();
        }
        assert_eq!(s.result, expected, "{what}: {} differs", s.vehicle);
        assert_eq!(s.full_pass, m.full_pass, "{what}: {}", s.vehicle);
    }
}

#[test]
fn spilled_frames_give_the_in_memory_and_batch_answer() {
    let messages = flight("swarm-sim/scenarios/swarm-demo.toml", 3);
    let in_memory = assert_equals_batch(&messages);
    // Blocks of 7 frames (a block boundary inside every target's stretch), one vehicle's
    // solve at a time, through a real temporary file.
    let file = boresight::spill::FileSpill::new().expect("temp file");
    let on_file = spilled(&messages, Box::new(file), 7, 1).expect("spills");
    assert_same(
        &on_file,
        &in_memory,
        "file, 7-frame blocks, one solve at a time",
    );
    // Blocks of one frame, every solve admitted together (the budget never binding).
    let in_ram =
        spilled(&messages, Box::new(MemorySpill::default()), 1, usize::MAX).expect("spills");
    assert_same(&in_ram, &in_memory, "1-frame blocks");
}

#[test]
fn a_spilled_disordered_log_waits_for_its_second_reading_in_id_order() {
    let mut messages = flight("swarm-sim/scenarios/swarm-demo.toml", 3);
    // The first vehicle in id order goes back in time: every later one waits for the
    // second reading to be handed over in order.
    let first = with_tracks(&messages)
        .into_iter()
        .next()
        .expect("a vehicle");
    let attitude: Vec<usize> = messages
        .iter()
        .enumerate()
        .filter(|(_, m)| matches!(m, Message::Attitude(a) if a.vehicle == first))
        .map(|(i, _)| i)
        .collect();
    messages.swap(attitude[500], attitude[540]);
    let in_memory = assert_equals_batch(&messages);
    assert_eq!(
        in_memory[0].full_pass,
        Some(FullPassReason::StreamOutOfOrder(Stream::Attitude))
    );
    let file = boresight::spill::FileSpill::new().expect("temp file");
    let on_file = spilled(&messages, Box::new(file), 5, 3000).expect("spills");
    assert_same(&on_file, &in_memory, "disordered, spilled");
}

/// A spill whose storage fails after `ok_blocks` blocks (a disk filling up).
struct FailingSpill {
    inner: MemorySpill,
    ok_blocks: usize,
}

impl Spill for FailingSpill {
    fn append(&mut self, bytes: &[u8]) -> Result<u64, SpillError> {
        if self.ok_blocks == 0 {
            return Err(SpillError::Write(std::io::Error::new(
                std::io::ErrorKind::StorageFull,
                "no space left",
            )));
        }
        self.ok_blocks -= 1;
        self.inner.append(bytes)
    }

    fn read_at(&self, offset: u64, into: &mut [u8]) -> Result<(), SpillError> {
        self.inner.read_at(offset, into)
    }
}

#[test]
fn a_failing_spill_fails_the_pass_with_its_cause() {
    let messages = flight("swarm-sim/scenarios/level-pass.toml", 5);
    let failing = FailingSpill {
        inner: MemorySpill::default(),
        ok_blocks: 3,
    };
    match spilled(&messages, Box::new(failing), 16, 1) {
        Err(LogError::Spill(SpillError::Write(e))) => {
            assert_eq!(e.kind(), std::io::ErrorKind::StorageFull)
        }
        other => panic!("expected the spill's write error, got {other:?}"),
    }
}
