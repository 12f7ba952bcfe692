//! The boresight estimation engine: pure, synchronous, allocation-light.
//!
//! From a vehicle's attitude, gimbal angles, tracked pixel and GNSS, and a cooperative
//! target's GNSS, it builds pairs of unit vectors (line of sight in the pod frame and in
//! the body frame, MODEL.md steps 1–5) and estimates the pod installation error
//! `R_pod_body` in closed form (weighted Wahba/Kabsch), with its covariance and an
//! observability verdict. No async runtime, no middleware: the offline CLI, the
//! calibrator daemon, the simulator and the benchmarks all call this same code.
//!
//! * [`rotation`], [`geodesy`], [`camera`]: conventions and models.
//! * [`align`]: streams at their own rates → inputs at a frame's exposure time.
//! * [`observation`]: inputs → one weighted pair of unit vectors.
//! * [`wahba`], [`statistical`]: the two estimators; [`residual`]: the paper's MAE;
//!   [`robust`]: the consensus that outlier gating starts from; [`suspect`]: targets whose
//!   broadcast positions disagree with the pod; [`time_offset`]: how late the tracker's
//!   and the gimbal's stamps are.
//! * [`clock_step`]: a step of a vehicle's own clock, seen against its GNSS.
//! * [`calibrate`]: the offline pipeline ([`diagnose`]: why, when the model does not
//!   fit); [`online`]: the same, one message at a time;
//!   [`compensate`]: using a calibration; [`locate`]: tracked targets located with it,
//!   frame by frame; [`predict`]: the pose when a command acts.
#![cfg_attr(not(test), warn(clippy::unwrap_used))]

pub mod align;
pub mod calibrate;
pub mod camera;
pub mod clock_step;
pub mod compensate;
pub mod diagnose;
pub(crate) mod frames;
pub mod geodesy;
pub mod locate;
pub mod observation;
pub mod online;
pub mod predict;
pub mod residual;
pub mod robust;
pub mod rotation;
pub mod spill;
pub mod statistical;
pub mod streaming;
pub mod suspect;
pub mod time_offset;
pub mod wahba;
