//! Horizon-stabilised gimbals read from files: the reference vehicle's streams, built from
//! every input as the MAVLink bridge builds them live (docs/MAVLINK.md, "Gimbal kinds";
//! docs/INPUTS.md).
//!
//! A horizon-stabilised gimbal reports the camera against G, a frame that is level and
//! turned to the carrying vehicle's heading or to north: not the pod frame. Calibrating
//! it means calibrating the error `E` of G against that nominal frame, which is the same
//! Wahba problem with G's nominal attitude in place of the vehicle's. A reader maps each
//! gimbal sample to a [`HorizonSample`] (the angles of `R_cam_G` and the sample's yaw
//! frame); over the merged stream of every input, [`References`] then makes, for each
//! carrying vehicle V with such a gimbal, the reference vehicle R:
//!
//! | V's | R's |
//! |---|---|
//! | `attitude` (ψ, θ, φ) | `attitude` (ψ, 0, 0) while the yaw is in the vehicle frame, (0, 0, 0) in the earth frame, at V's attitude stamps |
//! | [`HorizonSample`] | `gimbal`: the angles of `R_cam_G` |
//! | `geo` | `geo` at the pod centre: the antenna plus `R_ned_body · lever_arm` (V's latest attitude and mount) |
//! | `mount` | `mount` zero: the lever arm is applied to R's position already |
//! | `camera`, `track` | copies |
//!
//! V's own messages pass unchanged. R's attitude samples before the gimbal has said its
//! yaw frame (`yaw_frame = "from_flags"`) are dropped and counted, as are R's positions
//! before V's first attitude when the lever arm is not zero. A switch of the yaw frame
//! is counted: frames within one attitude interval of it are inconsistent.
//!
//! # Examples
//!
//! ```
//! use boresight_inputs::horizon::References;
//! use boresight_inputs::source::{HorizonSample, Record};
//! use boresight_inputs::vehicle::VehicleSettings;
//! use boresight_schemas::{Attitude, Gimbal, GimbalKind, GimbalYaw, Message, VehicleId, YawFrame};
//!
//! let uav = VehicleId::new("uav-1").unwrap();
//! let settings = VehicleSettings {
//!     gimbal: Some(GimbalKind::HorizonStabilised {
//!         yaw_frame: YawFrame::FromFlags,
//!         reference_vehicle: None,
//!     }),
//!     ..VehicleSettings::default()
//! };
//! let mut references = References::new([(&uav, &settings)]).unwrap();
//! let mut out = Vec::new();
//! let sample = Gimbal { vehicle: uav.clone(), stamp_ns: 1, yaw_rad: 0.1, pitch_rad: -0.5, roll_rad: 0.0 };
//! references.push(Record::Horizon(HorizonSample { gimbal: sample, yaw: GimbalYaw::Vehicle }), &mut |r| out.push(r));
//! let attitude = Attitude { vehicle: uav.clone(), stamp_ns: 2, yaw_rad: 1.0, pitch_rad: 0.1, roll_rad: 0.2 };
//! references.push(Record::Message(Message::Attitude(attitude)), &mut |r| out.push(r));
//! // The reference vehicle's gimbal, V's attitude, and R's attitude: level, V's heading.
//! assert_eq!(out.len(), 3);
//! let Record::Message(Message::Attitude(level)) = &out[2] else { panic!() };
//! assert_eq!(level.vehicle.as_str(), "uav-1-gimbal");
//! assert_eq!((level.yaw_rad, level.pitch_rad, level.roll_rad), (1.0, 0.0, 0.0));
//! ```

use std::collections::BTreeMap;

use boresight_engine::geodesy::Geodetic;
use boresight_engine::rotation::Euler321;
use boresight_schemas::{
    Attitude, Geo, Gimbal, GimbalKind, GimbalYaw, Message, Mount, VehicleId, VehicleIdError,
};
use nalgebra::{Rotation3, Vector3};

use crate::source::Record;
use crate::vehicle::VehicleSettings;

/// What a reference vehicle from a file is called when `reference_vehicle` is not set.
pub const DEFAULT_SUFFIX: &str = "-gimbal";

/// A reference vehicle's name that is not a valid vehicle id.
#[derive(Debug, thiserror::Error)]
#[error(
    "[vehicles.{vehicle}] gimbal: the reference vehicle `{vehicle}{DEFAULT_SUFFIX}` is not a valid vehicle id: set `reference_vehicle` in the gimbal's table"
)]
pub struct ReferenceNameError {
    /// The carrying vehicle.
    pub vehicle: VehicleId,
    /// Why the name is refused.
    #[source]
    pub source: VehicleIdError,
}

/// The reference vehicle of `vehicle`'s gimbal, `None` unless it is horizon-stabilised.
pub fn reference_vehicle(
    vehicle: &VehicleId,
    kind: &GimbalKind,
) -> Result<Option<VehicleId>, ReferenceNameError> {
    match kind {
        GimbalKind::JointAngles => Ok(None),
        GimbalKind::HorizonStabilised {
            reference_vehicle: Some(id),
            ..
        } => Ok(Some(id.clone())),
        GimbalKind::HorizonStabilised {
            reference_vehicle: None,
            ..
        } => VehicleId::new(format!("{vehicle}{DEFAULT_SUFFIX}"))
            .map(Some)
            .map_err(|source| ReferenceNameError {
                vehicle: vehicle.clone(),
                source,
            }),
    }
}

/// One carrying vehicle's state.
#[derive(Clone, Debug)]
struct Carrier {
    reference: VehicleId,
    /// The yaw frame of the latest sample (from the start when forced).
    yaw: Option<GimbalYaw>,
    /// Latest `R_body_ned`.
    body_from_ned: Option<Rotation3<f64>>,
    /// Latest lever arm, body FRD, metres.
    lever_arm_body_m: Vector3<f64>,
}

/// Builds every configured horizon-stabilised gimbal's reference vehicle from the merged
/// stream (see the module's table).
#[derive(Clone, Debug, Default)]
pub struct References {
    carriers: BTreeMap<VehicleId, Carrier>,
    dropped: BTreeMap<(VehicleId, &'static str), u64>,
    switches: BTreeMap<VehicleId, u64>,
}

impl References {
    /// References for every vehicle whose gimbal is configured horizon-stabilised.
    pub fn new<'a>(
        vehicles: impl IntoIterator<Item = (&'a VehicleId, &'a VehicleSettings)>,
    ) -> Result<Self, ReferenceNameError> {
        let mut carriers = BTreeMap::new();
        for (vehicle, settings) in vehicles {
            let Some(kind) = &settings.gimbal else {
                continue;
            };
            let Some(reference) = reference_vehicle(vehicle, kind)? else {
                continue;
            };
            let yaw = match kind {
                GimbalKind::HorizonStabilised { yaw_frame, .. } => yaw_frame.forced(),
                GimbalKind::JointAngles => None,
            };
            carriers.insert(
                vehicle.clone(),
                Carrier {
                    reference,
                    yaw,
                    body_from_ned: None,
                    lever_arm_body_m: Vector3::zeros(),
                },
            );
        }
        Ok(Self {
            carriers,
            ..Self::default()
        })
    }

    /// Whether no vehicle has a horizon-stabilised gimbal (every record passes unchanged).
    pub fn is_empty(&self) -> bool {
        self.carriers.is_empty()
    }

    /// (carrying vehicle, reference vehicle) pairs.
    pub fn pairs(&self) -> impl Iterator<Item = (&VehicleId, &VehicleId)> {
        self.carriers.iter().map(|(v, c)| (v, &c.reference))
    }

    /// Hands `record` on to `out`, with what it gives a reference vehicle after it. A
    /// [`Record::Horizon`] becomes the reference vehicle's gimbal.
    pub fn push(&mut self, record: Record, out: &mut impl FnMut(Record)) {
        let message = match record {
            Record::Horizon(sample) => {
                let vehicle = sample.gimbal.vehicle.clone();
                let Some(carrier) = self.carriers.get_mut(&vehicle) else {
                    // Readers make samples only for configured gimbals.
                    self.drop(&vehicle, "horizon_unconfigured");
                    return;
                };
                if carrier.yaw.is_some_and(|y| y != sample.yaw) {
                    *self.switches.entry(vehicle).or_default() += 1;
                }
                carrier.yaw = Some(sample.yaw);
                out(Record::Message(Message::Gimbal(Gimbal {
                    vehicle: carrier.reference.clone(),
                    ..sample.gimbal
                })));
                return;
            }
            Record::Message(m) => m,
            bad @ Record::Bad(_) => return out(bad),
        };
        let Some(carrier) = self.carriers.get_mut(message.vehicle()) else {
            return out(Record::Message(message));
        };
        let reference = carrier.reference.clone();
        let derived = match &message {
            Message::Attitude(a) => {
                carrier.body_from_ned = Some(
                    Euler321 {
                        yaw_rad: a.yaw_rad,
                        pitch_rad: a.pitch_rad,
                        roll_rad: a.roll_rad,
                    }
                    .to_rotation(),
                );
                match carrier.yaw {
                    Some(yaw) => Ok(Message::Attitude(Attitude {
                        vehicle: reference,
                        stamp_ns: a.stamp_ns,
                        yaw_rad: match yaw {
                            GimbalYaw::Vehicle => a.yaw_rad,
                            GimbalYaw::Earth => 0.0,
                        },
                        pitch_rad: 0.0,
                        roll_rad: 0.0,
                    })),
                    None => Err("reference_yaw_frame_unknown"),
                }
            }
            Message::Geo(g) => {
                let lever = carrier.lever_arm_body_m;
                let offset_ned = if lever.norm() == 0.0 {
                    Some(Vector3::zeros())
                } else {
                    carrier.body_from_ned.map(|r| r.inverse() * lever)
                };
                match offset_ned {
                    Some(offset_ned) => {
                        let pod = Geodetic::from_degrees(g.lat_deg, g.lon_deg, g.alt_m)
                            .offset_ned(&offset_ned);
                        Ok(Message::Geo(Geo {
                            vehicle: reference,
                            lat_deg: pod.lat_rad.to_degrees(),
                            lon_deg: pod.lon_rad.to_degrees(),
                            alt_m: pod.alt_m,
                            ..g.clone()
                        }))
                    }
                    None => Err("reference_geo_no_attitude"),
                }
            }
            Message::Mount(m) => {
                carrier.lever_arm_body_m = Vector3::from(m.lever_arm_m);
                Ok(Message::Mount(Mount {
                    vehicle: reference,
                    stamp_ns: m.stamp_ns,
                    lever_arm_m: [0.0; 3],
                }))
            }
            Message::Camera(c) => Ok(Message::Camera(boresight_schemas::Camera {
                vehicle: reference,
                ..c.clone()
            })),
            Message::Track(t) => Ok(Message::Track(boresight_schemas::Track {
                vehicle: reference,
                ..t.clone()
            })),
            // V's own gimbal stream would be joint angles: not this kind's.
            Message::Gimbal(_) => Err("reference_joint_gimbal_ignored"),
        };
        let vehicle = message.vehicle().clone();
        out(Record::Message(message));
        match derived {
            Ok(m) => out(Record::Message(m)),
            Err(reason) => self.drop(&vehicle, reason),
        }
    }

    fn drop(&mut self, vehicle: &VehicleId, reason: &'static str) {
        *self.dropped.entry((vehicle.clone(), reason)).or_default() += 1;
    }

    /// What was not used, in sentences for the caller's report.
    pub fn report(&self) -> Vec<String> {
        let mut out = Vec::new();
        for ((vehicle, reason), n) in &self.dropped {
            let reference = self.carriers.get(vehicle).map_or_else(
                || format!("{vehicle}{DEFAULT_SUFFIX}"),
                |c| c.reference.to_string(),
            );
            out.push(match *reason {
                "reference_yaw_frame_unknown" => format!(
                    "{reference}: {n} of {vehicle}'s attitude samples came before its gimbal said its yaw frame and give the reference frame nothing"
                ),
                "reference_geo_no_attitude" => format!(
                    "{reference}: {n} of {vehicle}'s positions came before its first attitude, which the lever arm needs, and give the pod centre nothing"
                ),
                "reference_joint_gimbal_ignored" => format!(
                    "{reference}: {n} gimbal messages of {vehicle} (joint angles) are not the horizon-stabilised gimbal its settings name and give the reference frame nothing"
                ),
                other => format!("{reference}: {n} samples dropped ({other})"),
            });
        }
        for (vehicle, n) in &self.switches {
            out.push(format!(
                "{vehicle}'s gimbal switched its yaw frame {n} times: frames within one attitude interval of a switch are inconsistent"
            ));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::source::{Bad, HorizonSample};
    use boresight_engine::rotation::to_euler_321;
    use boresight_schemas::{Camera, Track, YawFrame};

    fn id(s: &str) -> VehicleId {
        VehicleId::new(s).unwrap()
    }

    fn settings(yaw_frame: YawFrame) -> VehicleSettings {
        VehicleSettings {
            gimbal: Some(GimbalKind::HorizonStabilised {
                yaw_frame,
                reference_vehicle: None,
            }),
            ..VehicleSettings::default()
        }
    }

    fn run(references: &mut References, records: Vec<Record>) -> Vec<Message> {
        let mut out = Vec::new();
        for r in records {
            references.push(r, &mut |r| match r {
                Record::Message(m) => out.push(m),
                other => panic!("{other:?}"),
            });
        }
        out
    }

    fn euler(r: &Rotation3<f64>) -> [f64; 3] {
        let e = to_euler_321(r);
        [e.yaw_rad, e.pitch_rad, e.roll_rad]
    }

    fn rot(yaw_deg: f64, pitch_deg: f64, roll_deg: f64) -> Rotation3<f64> {
        Euler321 {
            yaw_rad: yaw_deg.to_radians(),
            pitch_rad: pitch_deg.to_radians(),
            roll_rad: roll_deg.to_radians(),
        }
        .to_rotation()
    }

    fn of(m: &Message) -> Rotation3<f64> {
        let (yaw_rad, pitch_rad, roll_rad) = match m {
            Message::Attitude(a) => (a.yaw_rad, a.pitch_rad, a.roll_rad),
            Message::Gimbal(g) => (g.yaw_rad, g.pitch_rad, g.roll_rad),
            other => panic!("{other:?}"),
        };
        Euler321 {
            yaw_rad,
            pitch_rad,
            roll_rad,
        }
        .to_rotation()
    }

    /// MODEL.md's forward model run on the reference vehicle's streams, with E as its
    /// "installation error", gives the camera's true attitude in NED: the calibration of
    /// R is E, for both yaw frames, whatever the vehicle's attitude.
    #[test]
    fn the_reference_streams_make_the_gimbal_error_the_installation_error() {
        let camera_from_pod = rot(-20.0, -35.0, 2.0);
        let pod_from_body = rot(4.0, 8.0, 0.5);
        let error = rot(1.2, 0.4, -0.3);
        for (yaw, frame) in [
            (GimbalYaw::Vehicle, YawFrame::Vehicle),
            (GimbalYaw::Earth, YawFrame::Earth),
        ] {
            let uav = id("uav-1");
            let mut references = References::new([(&uav, &settings(frame))]).unwrap();
            for (k, body_from_ned) in [rot(30.0, 5.0, 10.0), rot(-140.0, -3.0, -25.0)]
                .into_iter()
                .enumerate()
            {
                let camera_from_ned = camera_from_pod * pod_from_body * body_from_ned;
                let [heading, _, _] = euler(&body_from_ned);
                let nominal_from_ned = match yaw {
                    GimbalYaw::Vehicle => rot(heading.to_degrees(), 0.0, 0.0),
                    GimbalYaw::Earth => Rotation3::identity(),
                };
                // What the gimbal reports: the camera against its actual frame G.
                let camera_from_g = camera_from_ned * nominal_from_ned.inverse() * error.inverse();
                let [y, p, r] = euler(&body_from_ned);
                let [gy, gp, gr] = euler(&camera_from_g);
                let stamp_ns = 1_000 + k as u64;
                let out = run(
                    &mut references,
                    vec![
                        Record::Message(Message::Attitude(Attitude {
                            vehicle: uav.clone(),
                            stamp_ns,
                            yaw_rad: y,
                            pitch_rad: p,
                            roll_rad: r,
                        })),
                        Record::Horizon(HorizonSample {
                            gimbal: Gimbal {
                                vehicle: uav.clone(),
                                stamp_ns,
                                yaw_rad: gy,
                                pitch_rad: gp,
                                roll_rad: gr,
                            },
                            yaw,
                        }),
                    ],
                );
                assert_eq!(out.len(), 3, "{out:?}");
                assert_eq!(out[0].vehicle(), &uav);
                assert!(
                    out[1..]
                        .iter()
                        .all(|m| m.vehicle().as_str() == "uav-1-gimbal")
                );
                let modelled = of(&out[2]) * error * of(&out[1]);
                // Frobenius, not `angle()`: acos near 1 resolves only ~2e-8 rad.
                let diff = (modelled.matrix() - camera_from_ned.matrix()).norm();
                assert!(diff < 1e-12, "{yaw:?} attitude {k}: {diff}");
            }
        }
    }

    #[test]
    fn the_reference_position_is_the_pod_centre_and_its_lever_arm_zero() {
        let uav = id("uav-1");
        let mut references = References::new([(&uav, &settings(YawFrame::Vehicle))]).unwrap();
        let geo = Geo {
            vehicle: uav.clone(),
            stamp_ns: 3,
            lat_deg: 31.46,
            lon_deg: 104.68,
            alt_m: 700.0,
            vel_ned_mps: None,
            h_acc_m: Some(0.5),
            v_acc_m: None,
        };
        let out = run(
            &mut references,
            vec![
                Record::Message(Message::Mount(Mount {
                    vehicle: uav.clone(),
                    stamp_ns: 0,
                    lever_arm_m: [2.0, 0.0, 1.0],
                })),
                // Before any attitude the lever arm cannot be turned into NED.
                Record::Message(Message::Geo(geo.clone())),
                Record::Message(Message::Attitude(Attitude {
                    vehicle: uav.clone(),
                    stamp_ns: 2,
                    yaw_rad: 90f64.to_radians(),
                    pitch_rad: 0.0,
                    roll_rad: 0.0,
                })),
                Record::Message(Message::Geo(geo.clone())),
            ],
        );
        let Message::Mount(m) = &out[1] else {
            panic!("{out:?}")
        };
        assert_eq!(
            (m.vehicle.as_str(), m.lever_arm_m),
            ("uav-1-gimbal", [0.0; 3])
        );
        // Mount, its zero copy, the first fix alone, the attitude and its level copy, the
        // second fix and its pod centre.
        assert_eq!(out.len(), 7, "{out:?}");
        let Message::Geo(pod) = &out[6] else {
            panic!("{out:?}")
        };
        // Heading east: the pod is 2 m east of the antenna and 1 m below it.
        let antenna = Geodetic::from_degrees(geo.lat_deg, geo.lon_deg, geo.alt_m);
        let at = Geodetic::from_degrees(pod.lat_deg, pod.lon_deg, pod.alt_m);
        let ned = antenna.ned_from_ecef() * (at.to_ecef() - antenna.to_ecef());
        assert!((ned - Vector3::new(0.0, 2.0, 1.0)).norm() < 1e-6, "{ned}");
        assert_eq!(pod.h_acc_m, Some(0.5));
        assert!(
            references.report()[0]
                .contains("1 of uav-1's positions came before its first attitude")
        );
    }

    #[test]
    fn from_flags_waits_for_the_first_sample_and_counts_switches() {
        let uav = id("uav-1");
        let mut references = References::new([(&uav, &settings(YawFrame::FromFlags))]).unwrap();
        let attitude = |stamp_ns| {
            Record::Message(Message::Attitude(Attitude {
                vehicle: uav.clone(),
                stamp_ns,
                yaw_rad: 1.0,
                pitch_rad: 0.2,
                roll_rad: 0.1,
            }))
        };
        let sample = |stamp_ns, yaw| {
            Record::Horizon(HorizonSample {
                gimbal: Gimbal {
                    vehicle: uav.clone(),
                    stamp_ns,
                    yaw_rad: 0.0,
                    pitch_rad: -0.3,
                    roll_rad: 0.0,
                },
                yaw,
            })
        };
        let out = run(
            &mut references,
            vec![
                attitude(1),
                sample(2, GimbalYaw::Earth),
                attitude(3),
                sample(4, GimbalYaw::Vehicle),
                attitude(5),
            ],
        );
        let levels: Vec<f64> = out
            .iter()
            .filter_map(|m| match m {
                Message::Attitude(a) if a.vehicle.as_str() == "uav-1-gimbal" => Some(a.yaw_rad),
                _ => None,
            })
            .collect();
        assert_eq!(levels, [0.0, 1.0]);
        let report = references.report();
        assert!(
            report
                .iter()
                .any(|l| l.contains("1 of uav-1's attitude samples")),
            "{report:?}"
        );
        assert!(
            report
                .iter()
                .any(|l| l.contains("switched its yaw frame 1 times")),
            "{report:?}"
        );
    }

    #[test]
    fn other_vehicles_and_bad_records_pass_and_camera_and_tracks_are_copied() {
        let uav = id("uav-1");
        let joint = VehicleSettings {
            gimbal: Some(GimbalKind::JointAngles),
            ..VehicleSettings::default()
        };
        let named = VehicleSettings {
            gimbal: Some(GimbalKind::HorizonStabilised {
                yaw_frame: YawFrame::Earth,
                reference_vehicle: Some(id("pod-frame")),
            }),
            ..VehicleSettings::default()
        };
        let uav2 = id("uav-2");
        let mut references = References::new([(&uav, &named), (&uav2, &joint)]).unwrap();
        assert_eq!(references.pairs().count(), 1);
        let camera = Camera {
            vehicle: uav.clone(),
            stamp_ns: 0,
            focal_length_m: 0.025,
            pixel_pitch_m: [3e-6; 2],
            resolution_px: [1920, 1080],
            principal_point_px: [959.5, 539.5],
        };
        let track = Track {
            vehicle: uav.clone(),
            stamp_ns: 9,
            target: id("car-1"),
            pixel: [10.0, 20.0],
        };
        let mut out = Vec::new();
        for r in [
            Record::Message(Message::Camera(camera.clone())),
            Record::Message(Message::Track(track.clone())),
            Record::Message(Message::Track(Track {
                vehicle: uav2.clone(),
                ..track.clone()
            })),
            Record::Bad(Bad {
                offset: 7,
                line: None,
                reason: "test",
                detail: String::new(),
            }),
        ] {
            references.push(r, &mut |r| out.push(r));
        }
        assert_eq!(out.len(), 6);
        assert_eq!(
            out[1],
            Record::Message(Message::Camera(Camera {
                vehicle: id("pod-frame"),
                ..camera
            }))
        );
        assert_eq!(
            out[3],
            Record::Message(Message::Track(Track {
                vehicle: id("pod-frame"),
                ..track
            }))
        );
        assert!(matches!(out[5], Record::Bad(_)));
    }
}
