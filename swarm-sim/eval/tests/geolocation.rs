//! A target located at 1 km from the compensated line of sight, frame by frame as the
//! bridge publishes target fixes, with the online calibration in force
//! (`boresight_eval::geolocation`; the full figure is `boresight-eval geolocation`,
//! docs/ESTIMATOR.md, *Geolocation*).
//!
//! Truth: the simulator's marker position. Tolerances:
//! - per frame, the error is the sensors' (attitude 0.02°, gimbal 0.01°, 1 px: 0.4 m
//!   across the line of sight at 1 km, twice that along it at 30° below the horizon), so
//!   the calibrated fixes are judged against the same frames located with the true mount:
//!   their median within 5 %, and the calibration's own share (calibrated minus true-mount
//!   fix) under 0.1 m at the median (an RTK calibration is good to ~0.002°, 0.07 m at 1 km
//!   along the range);
//! - a second's mean fix within the 0.3 m at the median;
//! - uncalibrated, the ~2° mount error puts the fixes tens of metres off, so a locator
//!   that ignored the calibration fails every bar above by two orders of magnitude.

use boresight_eval::geolocation::{
    ATTITUDE_NOISE_DEG, Mount, calibration_share, campaign, per_frame, per_second,
};

#[test]
fn a_target_at_1_km_is_located_to_the_sensors_floor_with_the_online_calibration() {
    let runs = campaign(2, ATTITUDE_NOISE_DEG).expect("the flights run");
    for r in &runs {
        eprintln!(
            "seed {}: converged at {:?} s, final error {:.4}°, {} fixes, {} wrong-lock, {} not located",
            r.seed,
            r.converged_at_s,
            r.final_error_deg,
            r.fixes.len(),
            r.wrong_lock_fixes,
            r.unlocated
        );
        let t = r.converged_at_s.expect("the calibration converges");
        assert!(t <= 30.0, "seed {}: converged only at {t} s", r.seed);
        // A lap and a bit at 60 Hz less the first converged seconds and the dropouts.
        assert!(
            r.fixes.len() > 10_000,
            "seed {}: {} fixes",
            r.seed,
            r.fixes.len()
        );
        assert_eq!(r.unlocated, 0, "seed {}", r.seed);
        assert!(r.fixes.iter().all(|f| (900.0..1100.0).contains(&f.slant_m)));
    }
    let [cal, truth, none] = Mount::ALL.map(|m| per_frame(&runs, m));
    let share = calibration_share(&runs);
    let second = per_second(&runs, Mount::Calibrated);
    eprintln!("per frame: calibrated {cal:?}\n true mount {truth:?}\n uncalibrated {none:?}");
    eprintln!("calibration's share {share:?}\n1 s means {second:?}");
    assert!(
        cal.median_m <= 1.05 * truth.median_m,
        "calibrated {cal:?} against the true mount's {truth:?}"
    );
    assert!(share.median_m <= 0.1, "{share:?}");
    assert!(second.median_m <= 0.3, "{second:?}");
    assert!(none.median_m >= 10.0, "{none:?}");
}
