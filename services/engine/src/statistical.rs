//! The paper's statistical method (Section 3.2.2): mean azimuth and elevation
//! differences. Yaw and pitch only; biased for large errors or off-axis targets.

use crate::observation::Observation;
use crate::rotation::{azimuth_elevation, wrap_pi};

/// Running sums for the statistical yaw/pitch estimate: O(1) per observation.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StatisticalAccumulator {
    sum_d_az_rad: f64,
    sum_d_el_rad: f64,
    count: u64,
}

/// The statistical estimate.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StatisticalSolution {
    /// e_yaw ≈ mean(az_body − az_pod), radians.
    pub yaw_rad: f64,
    /// e_pitch ≈ mean(el_body − el_pod), radians.
    pub pitch_rad: f64,
    /// Number of observations averaged.
    pub count: u64,
}

impl StatisticalAccumulator {
    /// Adds one observation.
    pub fn add(&mut self, obs: &Observation) {
        let (az_b, el_b) = azimuth_elevation(&obs.l_body);
        let (az_p, el_p) = azimuth_elevation(&obs.p_pod);
        self.sum_d_az_rad += wrap_pi(az_b - az_p);
        self.sum_d_el_rad += el_b - el_p;
        self.count += 1;
    }

    /// The means, if any observation was added.
    pub fn solve(&self) -> Option<StatisticalSolution> {
        (self.count > 0).then(|| {
            let n = self.count as f64;
            StatisticalSolution {
                yaw_rad: self.sum_d_az_rad / n,
                pitch_rad: self.sum_d_el_rad / n,
                count: self.count,
            }
        })
    }
}
