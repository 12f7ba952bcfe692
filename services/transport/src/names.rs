//! Every zenoh key expression and iceoryx2 service name boresight uses.
//!
//! | what | zenoh key / iceoryx2 service | payload |
//! |---|---|---|
//! | a vehicle's GNSS, for its peers | `<root>/<vehicle>/geo` (zenoh) | `wire::encode(Message::Geo)` |
//! | its calibration (put ≥ 1 Hz, and a queryable) | `<root>/<vehicle>/calibration` | `wire::encode(Calibration)` |
//! | its calibrator's status | `<root>/<vehicle>/status` | `wire::encode(Status)` |
//! | liveliness | `<root>/<vehicle>/alive` (token) | — |
//! | point the gimbal at a geocoordinate (queryable of `boresight mavlink`) | `<root>/<vehicle>/point` | request and reply JSON (docs/MAVLINK.md) |
//! | the tracked object located with the calibration (known height) | `<root>/<vehicle>/target_fix` | `wire::encode(Message::Geo)` of the target |
//! | own streams on the vehicle | `<root>/<vehicle>/{attitude,gimbal,geo,track,camera,mount}` (iceoryx2) | `shm::*Sample` |
//!
//! `<root>` is `boresight/v1` unless configured otherwise; tests use a unique root per
//! test so that concurrent runs never see each other's services.

use boresight_schemas::VehicleId;

/// Default root of every key and service name.
pub const DEFAULT_ROOT: &str = "boresight/v1";

/// One of a vehicle's own streams on iceoryx2.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OwnStream {
    /// Attitude samples.
    Attitude,
    /// Gimbal encoder samples.
    Gimbal,
    /// Own GNSS fixes.
    Geo,
    /// Tracker output.
    Track,
    /// Camera intrinsics.
    Camera,
    /// Lever arm.
    Mount,
}

impl OwnStream {
    /// The last path segment.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Attitude => "attitude",
            Self::Gimbal => "gimbal",
            Self::Geo => "geo",
            Self::Track => "track",
            Self::Camera => "camera",
            Self::Mount => "mount",
        }
    }
}

/// A namespace: the root under which all keys and services live.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Names {
    root: String,
}

impl Default for Names {
    fn default() -> Self {
        Self {
            root: DEFAULT_ROOT.into(),
        }
    }
}

impl Names {
    /// A namespace under `root` (no leading or trailing `/`).
    pub fn new(root: impl Into<String>) -> Self {
        Self {
            root: root.into().trim_matches('/').to_string(),
        }
    }

    /// The root.
    pub fn root(&self) -> &str {
        &self.root
    }

    /// zenoh: a vehicle's GNSS.
    pub fn geo(&self, vehicle: &VehicleId) -> String {
        format!("{}/{vehicle}/geo", self.root)
    }

    /// zenoh: a vehicle's calibration (publication and queryable).
    pub fn calibration(&self, vehicle: &VehicleId) -> String {
        format!("{}/{vehicle}/calibration", self.root)
    }

    /// zenoh: every vehicle's calibration (for `status` without `--vehicle`).
    pub fn all_calibrations(&self) -> String {
        format!("{}/*/calibration", self.root)
    }

    /// zenoh: a calibrator's status.
    pub fn status(&self, vehicle: &VehicleId) -> String {
        format!("{}/{vehicle}/status", self.root)
    }

    /// zenoh: a vehicle's liveliness token.
    pub fn alive(&self, vehicle: &VehicleId) -> String {
        format!("{}/{vehicle}/alive", self.root)
    }

    /// zenoh: every liveliness token.
    pub fn all_alive(&self) -> String {
        format!("{}/*/alive", self.root)
    }

    /// zenoh: the queryable of a vehicle's MAVLink bridge that points its gimbal at a
    /// geocoordinate (`boresight point`).
    pub fn point_request(&self, vehicle: &VehicleId) -> String {
        format!("{}/{vehicle}/point", self.root)
    }

    /// zenoh: the geocoordinates of the object a vehicle's tracker follows, located from
    /// its pixel with the calibration applied.
    pub fn target_fix(&self, vehicle: &VehicleId) -> String {
        format!("{}/{vehicle}/target_fix", self.root)
    }

    /// The vehicle named by a key of this namespace (`<root>/<vehicle>/...`).
    pub fn vehicle_of(&self, key: &str) -> Option<VehicleId> {
        let rest = key.strip_prefix(&self.root)?.strip_prefix('/')?;
        VehicleId::new(rest.split('/').next()?).ok()
    }

    /// iceoryx2: one of a vehicle's own streams.
    pub fn own_stream(&self, vehicle: &VehicleId, stream: OwnStream) -> String {
        format!("{}/{vehicle}/{}", self.root, stream.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_documented_shapes_and_parse_back() {
        let n = Names::default();
        let v = VehicleId::new("uav-1").unwrap();
        assert_eq!(n.geo(&v), "boresight/v1/uav-1/geo");
        assert_eq!(n.calibration(&v), "boresight/v1/uav-1/calibration");
        assert_eq!(n.status(&v), "boresight/v1/uav-1/status");
        assert_eq!(n.alive(&v), "boresight/v1/uav-1/alive");
        assert_eq!(n.point_request(&v), "boresight/v1/uav-1/point");
        assert_eq!(n.target_fix(&v), "boresight/v1/uav-1/target_fix");
        assert_eq!(
            n.own_stream(&v, OwnStream::Track),
            "boresight/v1/uav-1/track"
        );
        assert_eq!(n.vehicle_of("boresight/v1/uav-1/geo"), Some(v));
        assert_eq!(n.vehicle_of("other/uav-1/geo"), None);
        assert_eq!(n.vehicle_of("boresight/v1/UAV/geo"), None);
        assert_eq!(
            Names::new("/t/x/").geo(&VehicleId::new("a").unwrap()),
            "t/x/a/geo"
        );
    }
}
