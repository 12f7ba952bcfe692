//! Recording live: what flows on zenoh (every vehicle's geo, calibration, status and
//! target fixes under one root) and, for vehicles hosted on this machine, their own
//! iceoryx2 streams, into one MCAP file until told to stop.
//!
//! ```text
//! zenoh <root>/*/{geo,calibration,status,target_fix} ─┐ callbacks
//! iceoryx2 own streams (per vehicle or fleet) ────────┤ shm thread (shm::receive)
//!                                                     ▼
//!                           channel ─▶ writer thread: Recorder, chunk closed every flush period
//!                                                     ▼ stop (signal, duration)
//!                                          summary + index + footer, fsync
//! ```
//!
//! The geo of a vehicle whose own streams are recorded goes into its `boresight.Message`
//! channel from iceoryx2 only (its calibrator republishes the same fixes on zenoh; taking
//! both would give `calibrate` every fix twice); its `LocationFix` view is what zenoh
//! carries, like every other vehicle's.

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use boresight_schemas::wire::decode_message;
use boresight_schemas::{Calibration, Message, Status, VehicleId};
use boresight_transport::bus::{Bus, BusError};
use boresight_transport::names::{Names, Topic};
use boresight_transport::shm::{self, Inputs, ReceiveOptions, ShmError};
use boresight_transport::zconfig::ZenohSettings;

use crate::write::{Counts, CreateError, FinishError, FlushError, Recorder, Source, WriteError};

/// What to record and where.
#[derive(Clone, Debug)]
pub struct Options {
    /// The MCAP file (created, truncated).
    pub out: PathBuf,
    /// The zenoh session's settings.
    pub zenoh: ZenohSettings,
    /// The namespace to record.
    pub names: Names,
    /// Own streams of vehicles hosted on this machine, from iceoryx2 (`None`: zenoh only).
    pub own: Option<Inputs>,
    /// Stop after this long (`None`: only on `stop`).
    pub duration: Option<Duration>,
    /// Close a chunk at least this often (what a killed recorder may lose).
    pub flush_period: Duration,
}

/// Why recording failed.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The file could not be created.
    #[error("cannot create the recording")]
    Create(#[from] CreateError),
    /// zenoh could not be opened or subscribed.
    #[error("zenoh")]
    Bus(#[from] BusError),
    /// The iceoryx2 receiver failed.
    #[error("iceoryx2 own streams")]
    Shm(#[source] ShmError),
    /// The iceoryx2 receiver did not come up in time.
    #[error("the iceoryx2 receiver did not start within {0:?}")]
    ShmStart(Duration),
    /// A thread of the recorder panicked.
    #[error("the {0} thread died")]
    Thread(&'static str),
    /// Writing failed (disk full, I/O error): the file holds what was flushed before.
    #[error("cannot write the recording")]
    Write(#[source] WriteError),
    /// A periodic flush failed.
    #[error("cannot flush the recording")]
    Flush(#[source] FlushError),
    /// The summary could not be written: the file is readable as a cut recording.
    #[error("cannot finish the recording")]
    Finish(#[source] FinishError),
}

/// What a recording session did.
#[derive(Debug, Default)]
pub struct Report {
    /// Messages per channel.
    pub counts: Counts,
    /// Payloads received that were not believed (undecodable, wrong key, invalid).
    pub bad_payloads: u64,
    /// Messages that could not be encoded (non-finite numbers) and were left out.
    pub unencodable: u64,
}

enum Event {
    Own(Message, u64),
    Geo(Message, u64),
    TargetFix(VehicleId, Message, u64),
    Calibration(Calibration, u64),
    Status(Status, u64),
    Bad,
    Stop,
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// The vehicles whose own streams are recorded from iceoryx2 (`None`: every vehicle of
/// the fleet services).
fn own_vehicles(own: &Option<Inputs>) -> Option<BTreeSet<VehicleId>> {
    match own {
        None => Some(BTreeSet::new()),
        Some(Inputs::Vehicles(v)) => Some(v.iter().cloned().collect()),
        Some(Inputs::Fleet { only }) => only.clone(),
    }
}

/// Writes events until `Stop`; finishes the file. Write errors end the recording.
fn write_loop(
    mut recorder: Recorder,
    events: mpsc::Receiver<Event>,
    own: Option<BTreeSet<VehicleId>>,
    flush_period: Duration,
) -> Result<Report, RecordError> {
    let mut report = Report::default();
    let mut last_flush = Instant::now();
    // With the fleet services and no vehicle named, a vehicle is hosted here once its own
    // streams appear on iceoryx2; until then (and for ground units, which have none) its
    // zenoh geo is the only copy and is recorded. Two copies of one fix are harmless: a
    // reader keeps equal samples of one stamp once.
    let mut seen_own: BTreeSet<VehicleId> = BTreeSet::new();
    loop {
        let event = match events.recv_timeout(flush_period) {
            Ok(e) => Some(e),
            Err(mpsc::RecvTimeoutError::Timeout) => None,
            Err(mpsc::RecvTimeoutError::Disconnected) => Some(Event::Stop),
        };
        let written = match event {
            None => Ok(()),
            Some(Event::Stop) => break,
            Some(Event::Bad) => {
                report.bad_payloads += 1;
                Ok(())
            }
            Some(Event::Own(m, t)) => {
                if own.is_none() && !seen_own.contains(m.vehicle()) {
                    seen_own.insert(m.vehicle().clone());
                }
                recorder.message(&m, Source::Iceoryx2, t)
            }
            Some(Event::Geo(m, t)) => {
                let mut r = Ok(());
                if let Message::Geo(g) = &m {
                    r = recorder.geo_fix(g, Source::Zenoh, t);
                    let hosted = match &own {
                        Some(set) => set.contains(&g.vehicle),
                        None => seen_own.contains(&g.vehicle),
                    };
                    if r.is_ok() && !hosted {
                        r = recorder.message(&m, Source::Zenoh, t);
                    }
                }
                r
            }
            Some(Event::TargetFix(by, Message::Geo(g), t)) => recorder.target_fix(&by, &g, t),
            Some(Event::TargetFix(..)) => Ok(()),
            Some(Event::Calibration(c, t)) => recorder.calibration(&c, t),
            Some(Event::Status(s, t)) => recorder.status(&s, t),
        };
        match written {
            Ok(()) => {}
            Err(WriteError::Encode { topic, source }) => {
                report.unencodable += 1;
                tracing::warn!(topic, "left out a message: {source}");
            }
            Err(e) => return Err(RecordError::Write(e)),
        }
        if last_flush.elapsed() >= flush_period {
            last_flush = Instant::now();
            recorder.flush().map_err(RecordError::Flush)?;
        }
    }
    report.counts = recorder.finish_file().map_err(RecordError::Finish)?;
    Ok(report)
}

/// Records until `stop` resolves or `options.duration` passes; `on_ready` is called
/// with the session's locators once every subscription is up (what a caller waits for
/// before producers start).
pub async fn record(
    options: Options,
    stop: impl std::future::Future<Output = ()>,
    on_ready: impl FnOnce(&[String]),
) -> Result<Report, RecordError> {
    let mut metadata = BTreeMap::new();
    metadata.insert("root".to_string(), options.names.root().to_string());
    let recorder = Recorder::create(&options.out, metadata)?;
    let (tx, rx) = mpsc::channel::<Event>();
    let own = own_vehicles(&options.own);
    let writer = {
        let own = own.clone();
        let period = options.flush_period;
        std::thread::Builder::new()
            .name("mcap-writer".into())
            .spawn(move || write_loop(recorder, rx, own, period))
            .map_err(|_| RecordError::Thread("writer"))?
    };
    let result = subscribe_and_wait(&options, tx.clone(), stop, on_ready).await;
    // Every source is gone (or never came): the writer finishes the file.
    let _ = tx.send(Event::Stop);
    drop(tx);
    let written = writer
        .join()
        .map_err(|_| RecordError::Thread("writer"))
        .and_then(|r| r);
    result?;
    written
}

async fn subscribe_and_wait(
    options: &Options,
    tx: mpsc::Sender<Event>,
    stop: impl std::future::Future<Output = ()>,
    on_ready: impl FnOnce(&[String]),
) -> Result<(), RecordError> {
    let bus = Bus::open(&options.zenoh, options.names.clone()).await?;
    let send = |tx: &mpsc::Sender<Event>, e: Event| {
        let _ = tx.send(e);
    };
    let geo = {
        let tx = tx.clone();
        bus.subscribe::<Message>(None, move |r| match r {
            Ok(m) => send(&tx, Event::Geo(m, now_ns())),
            Err(_) => send(&tx, Event::Bad),
        })
        .await?
    };
    let calibrations = {
        let tx = tx.clone();
        bus.subscribe::<Calibration>(None, move |r| match r {
            Ok(c) => send(&tx, Event::Calibration(c, now_ns())),
            Err(_) => send(&tx, Event::Bad),
        })
        .await?
    };
    let statuses = {
        let tx = tx.clone();
        bus.subscribe::<Status>(None, move |r| match r {
            Ok(s) => send(&tx, Event::Status(s, now_ns())),
            Err(_) => send(&tx, Event::Bad),
        })
        .await?
    };
    let target_fixes = {
        let tx = tx.clone();
        let names = options.names.clone();
        let key = names.all(Topic::TargetFix);
        bus.session()
            .declare_subscriber(key.clone())
            .callback(move |sample| {
                let by = match names.parse(sample.key_expr().as_str()) {
                    Some((v, Topic::TargetFix)) => v,
                    _ => return send(&tx, Event::Bad),
                };
                match decode_message(&sample.payload().to_bytes()) {
                    Ok(m @ Message::Geo(_)) if m.validate().is_ok() => {
                        send(&tx, Event::TargetFix(by, m, now_ns()))
                    }
                    _ => send(&tx, Event::Bad),
                }
            })
            .await
            .map_err(|source| BusError::Declare {
                what: "subscriber",
                key,
                source,
            })?
    };

    let shm_stop = Arc::new(AtomicBool::new(false));
    let shm_thread = match &options.own {
        None => None,
        Some(inputs) => {
            let (ready_tx, ready_rx) = mpsc::channel::<()>();
            let names = options.names.clone();
            let inputs = inputs.clone();
            let stop = shm_stop.clone();
            let tx = tx.clone();
            let handle = std::thread::Builder::new()
                .name("mcap-shm".into())
                .spawn(move || {
                    shm::cleanup_dead_nodes();
                    let receive = ReceiveOptions {
                        node_name: format!("boresight-record-{}", std::process::id()),
                        fallback: Duration::from_millis(50),
                    };
                    shm::receive(
                        &names,
                        &inputs,
                        &receive,
                        &stop,
                        || {
                            ready_tx.send(()).ok();
                        },
                        |batch| {
                            let t = now_ns();
                            for note in &batch.notes {
                                if let shm::StreamEvent::Lost(n) = note.event {
                                    tracing::warn!(
                                        stream = note.stream.as_str(),
                                        lost = n,
                                        "own-stream samples lost before the recorder read them"
                                    );
                                }
                            }
                            batch.samples.into_iter().all(|(_, m)| {
                                let event = match m {
                                    Ok(m) => Event::Own(m, t),
                                    Err(_) => Event::Bad,
                                };
                                tx.send(event).is_ok()
                            })
                        },
                    )
                })
                .map_err(|_| RecordError::Thread("iceoryx2"))?;
            let started = Duration::from_secs(10);
            let ready = tokio::task::spawn_blocking(move || ready_rx.recv_timeout(started))
                .await
                .map_err(|_| RecordError::Thread("iceoryx2"))?;
            if ready.is_err() {
                shm_stop.store(true, Ordering::Relaxed);
                return match handle.join() {
                    Ok(Err(e)) => Err(RecordError::Shm(e)),
                    Ok(Ok(())) => Err(RecordError::ShmStart(started)),
                    Err(_) => Err(RecordError::Thread("iceoryx2")),
                };
            }
            Some(handle)
        }
    };
    on_ready(&bus.locators().await);

    match options.duration {
        Some(d) => {
            tokio::select! {
                _ = stop => {}
                _ = tokio::time::sleep(d) => {}
            }
        }
        None => stop.await,
    }

    shm_stop.store(true, Ordering::Relaxed);
    drop((geo, calibrations, statuses));
    if let Err(e) = target_fixes.undeclare().await {
        tracing::warn!("cannot undeclare the target-fix subscriber: {e}");
    }
    let shm_result = match shm_thread {
        None => Ok(()),
        Some(h) => tokio::task::spawn_blocking(move || h.join())
            .await
            .map_err(|_| RecordError::Thread("iceoryx2"))?
            .map_err(|_| RecordError::Thread("iceoryx2"))?
            .map_err(RecordError::Shm),
    };
    bus.close().await?;
    shm_result
}

#[cfg(test)]
mod tests {
    use super::*;
    use boresight_schemas::{Attitude, Geo};

    fn geo(vehicle: &str, k: u64) -> Message {
        Message::Geo(Geo {
            vehicle: VehicleId::new(vehicle).unwrap(),
            stamp_ns: 1_780_000_000_000_000_000 + k * 100_000_000,
            lat_deg: 31.46 + 1e-6 * k as f64,
            lon_deg: 104.68,
            alt_m: 700.0,
            vel_ned_mps: None,
            h_acc_m: None,
            v_acc_m: None,
        })
    }

    fn attitude(vehicle: &str, k: u64) -> Message {
        Message::Attitude(Attitude {
            vehicle: VehicleId::new(vehicle).unwrap(),
            stamp_ns: 1_780_000_000_000_000_000 + k * 100_000_000,
            yaw_rad: 0.1,
            pitch_rad: 0.0,
            roll_rad: 0.0,
        })
    }

    /// The geo fixes of each vehicle in the recording, by vehicle.
    fn recorded_geo(
        events: Vec<Event>,
        own: Option<BTreeSet<VehicleId>>,
    ) -> BTreeMap<String, usize> {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.mcap");
        let recorder = Recorder::create(&path, BTreeMap::new()).unwrap();
        let (tx, rx) = mpsc::channel();
        for e in events {
            tx.send(e).unwrap();
        }
        tx.send(Event::Stop).unwrap();
        write_loop(recorder, rx, own, Duration::from_secs(1)).unwrap();
        let mut by_vehicle = BTreeMap::new();
        for m in crate::read_file(&path).unwrap().messages {
            if let Message::Geo(g) = m {
                *by_vehicle.entry(g.vehicle.to_string()).or_default() += 1;
            }
        }
        by_vehicle
    }

    #[test]
    fn fleet_inputs_with_no_vehicle_named_keep_every_ground_units_geo() {
        // uav-1 is hosted (its own streams arrive on iceoryx2, its geo among them and again
        // on zenoh); ugv-1 is a ground unit heard only on zenoh.
        let mut events = Vec::new();
        for k in 0..5 {
            events.push(Event::Geo(geo("ugv-1", k), 0));
            events.push(Event::Own(attitude("uav-1", k), 0));
            events.push(Event::Own(geo("uav-1", k), 0));
            events.push(Event::Geo(geo("uav-1", k), 0));
        }
        let got = recorded_geo(events, None);
        assert_eq!(got.get("ugv-1"), Some(&5), "{got:?}");
        // The hosted vehicle's fixes are its own streams', not doubled by zenoh's.
        assert_eq!(got.get("uav-1"), Some(&5), "{got:?}");
    }

    #[test]
    fn named_vehicles_are_hosted_and_others_are_recorded_from_zenoh() {
        let own: BTreeSet<VehicleId> = [VehicleId::new("uav-1").unwrap()].into();
        let events = vec![
            Event::Geo(geo("uav-1", 0), 0),
            Event::Geo(geo("ugv-1", 0), 0),
            Event::Own(geo("uav-1", 1), 0),
        ];
        let got = recorded_geo(events, Some(own));
        assert_eq!(got.get("ugv-1"), Some(&1), "{got:?}");
        assert_eq!(got.get("uav-1"), Some(&1), "only the own stream's: {got:?}");
    }
}
