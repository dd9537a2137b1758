//! What the paper claims (Sections IV, VI and VII), checked with servo-sim's engine on the
//! shipped scenarios: servod's control core in closed loop with the simulated camera and
//! robot (SE(3) integration, true intrinsics, hand-eye errors), stopped as soon as a point
//! leaves the image, as in the paper's experiments. Rates are over servo-sim's perturbations
//! (error directions and reference points); see docs/paper.md for the full table.

use servod::config::Scheme;
use servod_sim::scenario::Scenario;
use servod_sim::study::{
    load_scenario, run, study, variant, Calibration, LawChoice, Outcome, SimOptions, StudyRow, ADAPTIVE,
};

fn law(scheme: Scheme) -> LawChoice {
    LawChoice::new(scheme)
}

fn rate(rows: &[StudyRow], l: &LawChoice) -> f64 {
    row(rows, l).success_rate()
}

fn row<'a>(rows: &'a [StudyRow], l: &LawChoice) -> &'a StudyRow {
    rows.iter().find(|r| r.law == *l).expect("law in the study")
}

fn two_half_d_with_d() -> LawChoice {
    LawChoice {
        visibility: true,
        ..law(Scheme::TwoAndAHalfD)
    }
}

fn same_except_description(a: &Scenario, b: &Scenario) -> bool {
    Scenario {
        description: String::new(),
        ..a.clone()
    } == Scenario {
        description: String::new(),
        ..b.clone()
    }
}

#[test]
fn the_shipped_scenarios_are_the_studys_variants_zero() {
    let coarse = load_scenario("table-i-coarse").unwrap();
    for (name, cal) in [("table-i-exact", Calibration::Exact), ("table-i-bad", Calibration::Bad)] {
        assert!(
            same_except_description(&load_scenario(name).unwrap(), &variant(&coarse, cal, 0)),
            "{name}"
        );
    }
    let vii = load_scenario("section-vii").unwrap();
    assert!(same_except_description(
        &vii,
        &variant(&vii, Calibration::SectionVii, 0)
    ));
    // The Table I start really is the Table I displacement: uθ of x = R x* + t.
    let rel = coarse.initial.pose().inverse() * coarse.desired.pose();
    let tu = rel.rotation.scaled_axis().map(f64::to_degrees);
    assert!((tu - nalgebra::Vector3::new(28.1, -33.8, 96.1)).norm() < 1e-6, "{tu:?}");
    let t = rel.translation.vector.normalize();
    assert!((t - nalgebra::Vector3::new(-0.11, 0.99, 0.10).normalize()).norm() < 1e-9);
}

/// Section VI-B: "one target point leaves the image" with 2D servoing on this displacement.
#[test]
fn two_d_servoing_with_the_desired_interaction_matrix_loses_the_target_on_table_i() {
    for name in ["table-i-exact", "table-i-coarse"] {
        let s = load_scenario(name).unwrap();
        let r = run(&s, &law(Scheme::ImageBasedDesired), &SimOptions::default(), 0).unwrap();
        assert!(
            matches!(r.outcome, Outcome::LeftImage { .. }),
            "{name}: {:?}",
            r.outcome
        );
    }
}

/// Section VI-C: 2½D servoing converges with every mark in view, exact and coarse calibration.
#[test]
fn two_and_a_half_d_converges_on_table_i_under_exact_and_coarse_calibration() {
    for name in ["table-i-exact", "table-i-coarse"] {
        let s = load_scenario(name).unwrap();
        for l in [
            law(Scheme::TwoAndAHalfD),
            LawChoice {
                gain: ADAPTIVE,
                ..law(Scheme::TwoAndAHalfD)
            },
        ] {
            let r = run(&s, &l, &SimOptions::default(), 0).unwrap();
            assert!(r.outcome.converged(), "{name}, {}: {:?}", l.label(), r.outcome);
        }
    }
}

/// Section IV-B: with a perfect model the reference point moves along a straight line in
/// the image (its error decays as ė = −λe), while the other points need not.
#[test]
fn with_a_perfect_model_the_reference_point_moves_in_a_straight_line() {
    let mut s = load_scenario("table-i-exact").unwrap();
    s.d_star_guess = 0.6; // d̂* = d*
    let r = run(&s, &law(Scheme::TwoAndAHalfD), &SimOptions::default(), 0).unwrap();
    assert!(r.outcome.converged(), "{:?}", r.outcome);
    let deviation = |i: usize| {
        let (a, b) = (r.trace[0].pixels[i], r.trace.last().unwrap().pixels[i]);
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let len = dx.hypot(dy);
        r.trace
            .iter()
            .map(|smp| ((smp.pixels[i].0 - a.0) * dy - (smp.pixels[i].1 - a.1) * dx).abs() / len)
            .fold(0.0, f64::max)
    };
    let (reference, other) = (deviation(s.reference_point), deviation(0));
    eprintln!("largest distance from the straight line: reference point {reference:.3} px, point 0 {other:.1} px");
    // Measured 0.19 px (the screw is held over each 40 ms frame) against 29.8 px.
    assert!(reference < 1.0 && other > 10.0, "{reference} {other}");
}

/// Section VI: under coarse calibration the convergence domain of 2½D servoing is larger
/// than that of 3D and 2D servoing.
#[test]
fn under_coarse_calibration_two_and_a_half_d_succeeds_more_often_than_3d_and_2d() {
    let base = load_scenario("table-i-coarse").unwrap();
    let laws = [
        law(Scheme::TwoAndAHalfD),
        law(Scheme::PositionBased),
        law(Scheme::ImageBasedDesired),
    ];
    let rows = study(&base, Calibration::Coarse, &laws, 64, &SimOptions::default(), 2).unwrap();
    let (r25, r3, r2) = (rate(&rows, &laws[0]), rate(&rows, &laws[1]), rate(&rows, &laws[2]));
    eprintln!("coarse, 64 variants: 2½D {r25:.2}, 3D {r3:.2}, 2D L(s*,Z*) {r2:.2}");
    // Measured 1.00, 0.95, 0.00.
    assert!(r25 > r3 && r25 > r2, "{r25} {r3} {r2}");
    assert_eq!(row(&rows, &laws[0]).left_image, 0);
}

/// Section VI-2: bad calibration. The paper's 2½D run converges; over the study's 64 error
/// patterns it converges in a minority of runs, more often than 3D servoing and 2D servoing
/// with L(s*, Z*). Not claimed by the paper and measured here: 2D servoing with the current
/// L and the depths 2½D reconstructs does better than both (printed, not asserted).
#[test]
fn under_bad_calibration_two_and_a_half_d_does_better_than_3d_and_2d_with_the_desired_l() {
    let base = load_scenario("table-i-coarse").unwrap();
    let laws = [
        law(Scheme::TwoAndAHalfD),
        law(Scheme::PositionBased),
        law(Scheme::ImageBasedDesired),
        law(Scheme::ImageBasedCurrent),
    ];
    let rows = study(&base, Calibration::Bad, &laws, 64, &SimOptions::default(), 2).unwrap();
    let rates: Vec<f64> = laws.iter().map(|l| rate(&rows, l)).collect();
    eprintln!(
        "bad, 64 variants: 2½D {:.2}, 3D {:.2}, 2D L(s*,Z*) {:.2}, 2D L(s,Ẑ) {:.2}",
        rates[0], rates[1], rates[2], rates[3]
    );
    // Measured 0.39, 0.31, 0.00, 0.75.
    assert!(rates[0] > rates[1] && rates[0] > rates[2], "{rates:?}");
}

/// Section VII: with 20 cm and 20° hand-eye errors, D keeps the target in view and raises
/// 2½D's success rate well above D = I; where D fails, it is by stalling with its gains
/// near zero, which servo-sim detects and reports.
#[test]
fn with_the_section_vii_errors_d_raises_the_success_rate_and_its_failures_are_stalls() {
    let base = load_scenario("section-vii").unwrap();
    let (plain, with_d) = (law(Scheme::TwoAndAHalfD), two_half_d_with_d());
    let rows = study(
        &base,
        Calibration::SectionVii,
        &[plain, with_d],
        64,
        &SimOptions::default(),
        2,
    )
    .unwrap();
    let (a, b) = (row(&rows, &plain), row(&rows, &with_d));
    eprintln!(
        "section VII, 64 variants: D = I {:.2} ({} left the image), D {:.2} ({} left the image, {} stalls, {} with D ≈ 0)",
        a.success_rate(),
        a.left_image,
        b.success_rate(),
        b.left_image,
        b.stalled.0,
        b.stalled.1
    );
    // Measured 0.16 (54 left the image) against 0.59 (12 left, 14 stalls, 13 with D ≈ 0).
    assert!(
        b.success_rate() >= 2.0 * a.success_rate(),
        "{} vs {}",
        b.success_rate(),
        a.success_rate()
    );
    assert!(b.left_image * 2 < a.left_image);
    assert!(b.stalled.1 > 0, "the stall detection saw no stall with D near zero");
}

/// servod's remedy for D's stalls (not in the paper): after 1 s with f_u·f_v < 0.05, the
/// point nearest the border becomes the reference point. It must do better than D alone
/// where D stalls (Section VII) and change nothing where D does not act (coarse).
#[test]
fn the_reference_switch_recovers_most_of_ds_stalls() {
    let switch = LawChoice {
        switch_reference: true,
        ..two_half_d_with_d()
    };
    let vii = load_scenario("section-vii").unwrap();
    let laws = [two_half_d_with_d(), switch];
    let rows = study(&vii, Calibration::SectionVii, &laws, 64, &SimOptions::default(), 2).unwrap();
    let (d, s) = (row(&rows, &laws[0]), row(&rows, &laws[1]));
    eprintln!(
        "section VII, 64 variants: D {:.2} ({} stalls), D + switch {:.2} ({} stalls, {} left the image)",
        d.success_rate(),
        d.stalled.0,
        s.success_rate(),
        s.stalled.0,
        s.left_image
    );
    // Measured 0.59 (14 stalls) against 0.83 (10 stalls, 1 left the image).
    assert!(
        s.success_rate() > d.success_rate() + 0.1,
        "{} vs {}",
        s.success_rate(),
        d.success_rate()
    );
    let coarse = load_scenario("table-i-coarse").unwrap();
    let rows = study(&coarse, Calibration::Coarse, &laws, 16, &SimOptions::default(), 2).unwrap();
    assert_eq!(rows[0].outcomes, rows[1].outcomes);
}

/// The switch itself: a point held 5 px from the top border makes f_v ≈ 0; after
/// `SWITCH_AFTER` such frames it becomes the reference point, and never without the option.
#[test]
fn a_point_held_at_the_border_becomes_the_reference_point() {
    use servod::core::step::SWITCH_AFTER;
    use servod::core::Controller;
    // A scene whose topmost point is not the configured reference point 0.
    let (s, top) = (0..)
        .map(|seed| {
            let s = servod_truth::random_scene(seed, 6);
            let top = (0..6)
                .min_by(|&a, &b| s.desired_px.xy[a].y.total_cmp(&s.desired_px.xy[b].y))
                .unwrap();
            (s, top)
        })
        .find(|&(_, top)| top != 0)
        .unwrap();
    let mut current = s.desired_px;
    let shift = current.xy[top].y - 5.0;
    for i in 0..6 {
        current.xy[i].y -= shift;
    }
    for (switch, want) in [(true, top), (false, 0)] {
        let mut file = servod_truth::config_file(&s.desired_px, &s.intrinsics, s.d_star, servod_truth::constant(0.5));
        file.law.visibility = Some(servod::config::VisibilitySection {
            switch_reference: switch,
            ..Default::default()
        });
        let mut ctl = Controller::new(servod_truth::config(&file).controller);
        for k in 0..SWITCH_AFTER {
            let out = ctl.step(&current).unwrap();
            assert_eq!(out.reference_point, 0, "step {k}");
            assert!(out.factors.f_v < 0.05, "f_v = {}", out.factors.f_v);
        }
        assert_eq!(
            ctl.step(&current).unwrap().reference_point,
            want,
            "switch_reference: {switch}"
        );
        // Through the pipeline, as the Status reports it.
        let mut pipe = servod::cycle::pipeline::Pipeline::new(&servod_truth::config(&file));
        let mut last = None;
        for k in 0..=u64::from(SWITCH_AFTER) {
            // A live camera's points are never bit-identical from frame to frame (servod
            // stops on a frozen stream): 1e-9 px of jitter.
            let mut points = current;
            points.xy[top].x += 1e-9 * (k % 2) as f64;
            let frame = servod::cycle::frame::Frame {
                seq: k + 1,
                stamp_ns: 1_000_000_000 + k * 40_000_000,
                count: 6,
                points,
            };
            last = Some(pipe.tick(frame.stamp_ns, Some(&frame)));
        }
        assert_eq!(last.unwrap().reference_point as usize, want);
        // After a switch the configured point may leave the view: frames stay usable.
        let mut without_0 = current;
        without_0.valid &= !1;
        let next = u64::from(SWITCH_AFTER) + 1;
        let frame = servod::cycle::frame::Frame {
            seq: next + 1,
            stamp_ns: 1_000_000_000 + next * 40_000_000,
            count: 6,
            points: without_0,
        };
        let status = pipe.tick(frame.stamp_ns, Some(&frame)).status;
        let usable = !matches!(status, servod::cycle::status::StatusCode::InvalidFrame);
        assert_eq!(usable, switch, "{status:?}");
    }
}

/// servod's stall check (safety.stall_time_ms, default 10 s) changes no run that converges
/// without it, over every law, every calibration of the study and its perturbations — D's
/// slow phases near the border included: the same runs converge, in the same number of
/// frames. Runs it does end are ones that were not converging.
#[test]
fn the_default_stall_check_changes_no_run_that_converges_without_it() {
    let off = SimOptions {
        servod_stall_check: false,
        ..SimOptions::default()
    };
    let (mut compared, mut changed_non_converging) = (0, 0);
    for (name, cal) in [
        ("table-i-coarse", Calibration::Exact),
        ("table-i-coarse", Calibration::Coarse),
        ("table-i-coarse", Calibration::Bad),
        ("section-vii", Calibration::SectionVii),
    ] {
        let base = load_scenario(name).unwrap();
        let laws = LawChoice::all();
        let with = study(&base, cal, &laws, 16, &SimOptions::default(), 2).unwrap();
        let without = study(&base, cal, &laws, 16, &off, 2).unwrap();
        for (a, b) in with.iter().zip(&without) {
            for (k, (oa, ob)) in a.outcomes.iter().zip(&b.outcomes).enumerate() {
                if let Outcome::Converged { .. } = ob {
                    compared += 1;
                    assert_eq!(
                        oa, ob,
                        "{name} {cal:?} {:?} variant {k}: the stall check changed a converging run",
                        a.law
                    );
                } else if oa != ob {
                    changed_non_converging += 1;
                }
            }
        }
    }
    eprintln!("{compared} converging runs unchanged; {changed_non_converging} non-converging runs ended differently");
    assert!(compared > 200, "only {compared} converging runs compared");
}
