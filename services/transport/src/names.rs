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
//! | "samples wait" on a vehicle's own streams | `<root>/<vehicle>/wake` (iceoryx2 event) | — |
//! | many vehicles' own streams on one host | `<root>/@fleet/{attitude,…,mount}` (iceoryx2, slices) | `[shm::FleetSample<_>]` |
//! | "samples wait" on the fleet streams | `<root>/@fleet/wake` (iceoryx2 event) | — |
//!
//! Every zenoh key is built by [`Names::key`] and parsed back by [`Names::parse`], so the
//! two can never disagree. `@` is not a vehicle-id character: no vehicle's names can
//! collide with the fleet's.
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

/// What a zenoh key of a vehicle carries: its last path segment.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Topic {
    /// The vehicle's GNSS, for its peers.
    Geo,
    /// Its calibration (publication and queryable).
    Calibration,
    /// Its calibrator's status.
    Status,
    /// Its liveliness token.
    Alive,
    /// The queryable of its MAVLink bridge that aims the gimbal.
    Point,
    /// The object its tracker follows, located with the calibration.
    TargetFix,
}

impl Topic {
    /// Every topic.
    pub const ALL: [Topic; 6] = [
        Self::Geo,
        Self::Calibration,
        Self::Status,
        Self::Alive,
        Self::Point,
        Self::TargetFix,
    ];

    /// The last path segment.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Geo => "geo",
            Self::Calibration => "calibration",
            Self::Status => "status",
            Self::Alive => "alive",
            Self::Point => "point",
            Self::TargetFix => "target_fix",
        }
    }

    fn from_segment(segment: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|t| t.as_str() == segment)
    }
}

/// The segment under the root that holds the fleet services (not a vehicle id).
const FLEET: &str = "@fleet";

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

    /// zenoh: the key of one vehicle's topic.
    pub fn key(&self, vehicle: &VehicleId, topic: Topic) -> String {
        format!("{}/{vehicle}/{}", self.root, topic.as_str())
    }

    /// zenoh: the key expression of one topic of every vehicle.
    pub fn all(&self, topic: Topic) -> String {
        format!("{}/*/{}", self.root, topic.as_str())
    }

    /// zenoh: the vehicle and topic of a key of this namespace; `None` for anything else
    /// (another root, a malformed id, an unknown topic, extra segments).
    pub fn parse(&self, key: &str) -> Option<(VehicleId, Topic)> {
        let rest = key.strip_prefix(&self.root)?.strip_prefix('/')?;
        let (vehicle, topic) = rest.split_once('/')?;
        Some((VehicleId::new(vehicle).ok()?, Topic::from_segment(topic)?))
    }

    /// zenoh: a vehicle's GNSS.
    pub fn geo(&self, vehicle: &VehicleId) -> String {
        self.key(vehicle, Topic::Geo)
    }

    /// zenoh: a vehicle's calibration (publication and queryable).
    pub fn calibration(&self, vehicle: &VehicleId) -> String {
        self.key(vehicle, Topic::Calibration)
    }

    /// zenoh: every vehicle's calibration (for `status` without `--vehicle`).
    pub fn all_calibrations(&self) -> String {
        self.all(Topic::Calibration)
    }

    /// zenoh: a calibrator's status.
    pub fn status(&self, vehicle: &VehicleId) -> String {
        self.key(vehicle, Topic::Status)
    }

    /// zenoh: a vehicle's liveliness token.
    pub fn alive(&self, vehicle: &VehicleId) -> String {
        self.key(vehicle, Topic::Alive)
    }

    /// zenoh: every liveliness token.
    pub fn all_alive(&self) -> String {
        self.all(Topic::Alive)
    }

    /// zenoh: the queryable of a vehicle's MAVLink bridge that points its gimbal at a
    /// geocoordinate (`boresight point`).
    pub fn point_request(&self, vehicle: &VehicleId) -> String {
        self.key(vehicle, Topic::Point)
    }

    /// zenoh: the geocoordinates of the object a vehicle's tracker follows, located from
    /// its pixel with the calibration applied.
    pub fn target_fix(&self, vehicle: &VehicleId) -> String {
        self.key(vehicle, Topic::TargetFix)
    }

    /// zenoh: every key of one vehicle (`<root>/<vehicle>/**`), for access control.
    pub fn vehicle_subtree(&self, vehicle: &VehicleId) -> String {
        format!("{}/{vehicle}/**", self.root)
    }

    /// zenoh: every key of the namespace (`<root>/**`), for access control.
    pub fn subtree(&self) -> String {
        format!("{}/**", self.root)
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

    /// iceoryx2: the event service producers notify after publishing on a vehicle's own
    /// streams, so that its calibrator wakes on data instead of polling.
    pub fn own_wake(&self, vehicle: &VehicleId) -> String {
        format!("{}/{vehicle}/wake", self.root)
    }

    /// iceoryx2: one stream of the fleet services (many vehicles' samples per slice).
    pub fn fleet_stream(&self, stream: OwnStream) -> String {
        format!("{}/{FLEET}/{}", self.root, stream.as_str())
    }

    /// iceoryx2: the event service of the fleet streams.
    pub fn fleet_wake(&self) -> String {
        format!("{}/{FLEET}/wake", self.root)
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
        assert_eq!(n.vehicle_of("boresight/v1/uav-1/geo"), Some(v.clone()));
        assert_eq!(n.vehicle_of("other/uav-1/geo"), None);
        assert_eq!(n.vehicle_of("boresight/v1/UAV/geo"), None);
        assert_eq!(
            Names::new("/t/x/").geo(&VehicleId::new("a").unwrap()),
            "t/x/a/geo"
        );
        assert_eq!(n.own_wake(&v), "boresight/v1/uav-1/wake");
        assert_eq!(
            n.fleet_stream(OwnStream::Gimbal),
            "boresight/v1/@fleet/gimbal"
        );
    }

    #[test]
    fn every_key_parses_back_to_what_built_it() {
        let n = Names::new("t/1");
        let v = VehicleId::new("ugv-7").unwrap();
        for topic in Topic::ALL {
            assert_eq!(n.parse(&n.key(&v, topic)), Some((v.clone(), topic)));
        }
        assert_eq!(n.parse("t/1/ugv-7/geo/extra"), None);
        assert_eq!(n.parse("t/1/ugv-7/nonsense"), None);
        assert_eq!(n.parse("t/2/ugv-7/geo"), None);
        assert_eq!(n.parse("t/1/@fleet/geo"), None);
        assert_eq!(n.parse("t/1"), None);
        assert_eq!(n.all(Topic::Status), "t/1/*/status");
    }
}
