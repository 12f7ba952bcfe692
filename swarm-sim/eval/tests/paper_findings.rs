//! The paper's qualitative findings hold in simulation (one Monte Carlo run each, to keep
//! CI fast; `boresight-eval paper --runs 20` gives stable numbers).

use boresight_eval::paper;

#[test]
fn long_band_beats_short_band_and_optimal_at_least_matches_statistical() {
    let (bands, _) = paper::table1(1).expect("table 1 runs");
    let (short, long) = (&bands[0].accuracy, &bands[1].accuracy);
    // The paper's figure: long-range MAE is smaller on both axes for both methods.
    for (name, s, l) in [
        (
            "statistical",
            short.statistical_mae_deg,
            long.statistical_mae_deg,
        ),
        ("optimal", short.optimal_mae_deg, long.optimal_mae_deg),
    ] {
        assert!(
            l.0 < s.0 && l.1 < s.1,
            "{name}: long {l:?} not better than short {s:?}"
        );
    }
    // Optimal is at least as accurate as statistical (MAE, with 5 % slack because the
    // optimal method minimises squared vector residuals, not this MAE), and closer to
    // the truth.
    for b in &bands {
        let a = &b.accuracy;
        let opt = a.optimal_mae_deg.0 + a.optimal_mae_deg.1;
        let stat = a.statistical_mae_deg.0 + a.statistical_mae_deg.1;
        assert!(
            opt <= 1.05 * stat,
            "{:?}: optimal {opt} vs statistical {stat}",
            b.band_m
        );
        assert!(
            a.optimal_true_deg <= a.statistical_true_deg,
            "{:?}: {a:?}",
            b.band_m
        );
    }
}

#[test]
fn same_regime_beats_cross_regime_with_a_course_reporting_autopilot() {
    let (groups, _, _, _) = paper::table2_3(1).expect("table 2 runs");
    let total = |g: &paper::GroupResult| g.optimal_mae_deg.0 + g.optimal_mae_deg.1;
    for same in [&groups[0], &groups[1]] {
        for cross in [&groups[2], &groups[3]] {
            assert!(
                2.0 * total(same) < total(cross),
                "group {} ({}) not clearly better than group {} ({})",
                same.group,
                total(same),
                cross.group,
                total(cross)
            );
        }
    }
    // Groups 3–4 are biased (Figs 7–8: means off zero), groups 1–2 are not.
    assert!(
        groups[2].optimal_mean_deg.0.abs() > 5.0 * groups[0].optimal_mean_deg.0.abs().max(0.02)
    );
}

#[test]
fn large_installation_errors_are_calibrated() {
    let (mae, (stat_true, opt_true), _) = paper::fig9(1).expect("fig 9 runs");
    // Uncalibrated: degrees off; optimal: a hundredth of that; statistical (biased for
    // large angles, MODEL.md): in between.
    assert!(mae[0].0 > 2.0 && mae[0].1 > 5.0, "{mae:?}");
    assert!(mae[2].0 < 0.1 && mae[2].1 < 0.1, "{mae:?}");
    assert!(
        opt_true < stat_true && opt_true < 0.3,
        "optimal {opt_true}, statistical {stat_true}"
    );
}
