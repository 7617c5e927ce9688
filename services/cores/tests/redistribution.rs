//! The redistribution optimiser against the paper (docs/paper.md §4) and against brute force.
#![allow(clippy::unwrap_used)]

use hwlv_cores::planner::redistribution::objective_at;
use hwlv_cores::planner::{
    optimise, plan_support, x_bounds, RedistributionError, RedistributionProblem,
};
use hwlv_model::{BoundsMode, Config, LegId, RobotModel};
use nalgebra::Point2;
use proptest::prelude::*;

const TOL: f64 = 1e-4;

fn setup() -> (Config, RobotModel) {
    let c = Config::default();
    let m = RobotModel::from_config(&c);
    (c, m)
}

fn nominal_problem(
    m: &RobotModel,
    lift: LegId,
    mode: BoundsMode,
    margin_deg: f64,
) -> RedistributionProblem {
    let ankles = m.nominal_ankles();
    let contacts = ankles.map(|a| Point2::new(a.x, a.y));
    let bounds = x_bounds(m, mode, &ankles, margin_deg.to_radians()).unwrap();
    RedistributionProblem::equal_loads(lift, contacts, bounds)
}

/// The leg diagonal to `lift`.
fn diagonal(lift: LegId) -> LegId {
    match lift {
        LegId::Leg1 => LegId::Leg4,
        LegId::Leg2 => LegId::Leg3,
        LegId::Leg3 => LegId::Leg2,
        LegId::Leg4 => LegId::Leg1,
    }
}

#[test]
fn nominal_support_matches_the_paper() {
    let (c, m) = setup();
    for lift in LegId::ALL {
        let plan = plan_support(&c, &m, lift, BoundsMode::Paper, &m.nominal_angles()).unwrap();
        assert!(
            (plan.nominal_d_pr_m - 0.07324).abs() < TOL,
            "{lift}: {}",
            plan.nominal_d_pr_m
        );
        assert!(
            (plan.nominal_mos_m - 0.07324).abs() < TOL,
            "{lift}: {}",
            plan.nominal_mos_m
        );
    }
}

#[test]
fn paper_bounds_move_the_diagonal_leg_to_the_middle() {
    let (_, m) = setup();
    for lift in LegId::ALL {
        let r = optimise(&nominal_problem(&m, lift, BoundsMode::Paper, 20.0)).unwrap();
        assert!(
            (r.d_pr_m - 0.05166).abs() < TOL,
            "{lift}: D_pr {}",
            r.d_pr_m
        );
        assert!((r.mos_m - 0.09278).abs() < TOL, "{lift}: MoS {}", r.mos_m);
        // Wait: the paper's leg3 for leg1 lifted is the rear *right* leg, i.e. the one on the
        // lifted leg's side at the other end — the erratum (0, −0.155).
        let moved = LegId::ALL
            .into_iter()
            .filter(|l| r.dx_m[l.index()].abs() > 1e-4)
            .collect::<Vec<_>>();
        assert_eq!(moved.len(), 1, "{lift}: moved {moved:?} ({:?})", r.dx_m);
        let mover = moved[0];
        assert!(
            r.contacts_m[mover.index()].x.abs() < TOL,
            "{lift}: {mover} at {}",
            r.contacts_m[mover.index()]
        );
        assert_ne!(
            mover,
            diagonal(lift),
            "the leg on the lifted leg's side moves, as in the paper"
        );
        assert_eq!(mover.is_right(), lift.is_right());
        assert_ne!(mover.is_front(), lift.is_front());
    }
}

#[test]
fn leg1_paper_result_is_the_errata_position() {
    let (_, m) = setup();
    let r = optimise(&nominal_problem(&m, LegId::Leg1, BoundsMode::Paper, 20.0)).unwrap();
    // docs/paper.md §2 erratum: (x3, y3) = (0, −0.155).
    let p3 = r.contacts_m[LegId::Leg3.index()];
    assert!(p3.x.abs() < TOL && (p3.y + 0.155).abs() < 1e-12, "{p3}");
    // 1.4× less chassis travel, 1.3× more margin than nominal.
    assert!((0.07324 / r.d_pr_m - 1.4).abs() < 0.05);
    assert!((r.mos_m / 0.07324 - 1.3).abs() < 0.05);
}

#[test]
fn kinematic_bounds_reach_more_margin_at_the_same_travel() {
    let (c, m) = setup();
    for lift in LegId::ALL {
        let r = optimise(&nominal_problem(&m, lift, BoundsMode::Kinematic, 20.0)).unwrap();
        assert!(
            (r.d_pr_m - 0.05166).abs() < TOL,
            "{lift}: D_pr {}",
            r.d_pr_m
        );
        assert!((r.mos_m - 0.10333).abs() < TOL, "{lift}: MoS {}", r.mos_m);
        // The whole plan (bounds also reachable after the leg-mass-aware chassis shift).
        let plan = plan_support(&c, &m, lift, BoundsMode::Kinematic, &m.nominal_angles()).unwrap();
        assert!(
            (plan.optimised.d_pr_m - 0.05166).abs() < TOL,
            "{lift}: plan D_pr {}",
            plan.optimised.d_pr_m
        );
        assert!(
            (plan.optimised.mos_m - 0.10333).abs() < TOL,
            "{lift}: plan MoS {}",
            plan.optimised.mos_m
        );
        assert!(plan.shift.unreachable.is_empty());
    }
}

#[test]
fn flat_optimum_picks_the_least_leg_travel() {
    let (_, m) = setup();
    let p = nominal_problem(&m, LegId::Leg1, BoundsMode::Kinematic, 20.0);
    let r = optimise(&p).unwrap();
    let travel = |dx: &[f64; 4]| dx.iter().map(|d| d * d).sum::<f64>();
    let best = travel(&r.dx_m);
    // No grid point with an objective as good moves the legs less.
    let support: Vec<LegId> = LegId::ALL.into_iter().filter(|l| *l != p.lifted).collect();
    let n = 60;
    let axis = |l: LegId| {
        let (lo, hi) = p.x_bounds_m[l.index()];
        (0..=n).map(move |i| lo + (hi - lo) * i as f64 / n as f64)
    };
    for a in axis(support[0]) {
        for b in axis(support[1]) {
            for cc in axis(support[2]) {
                let x = [a, b, cc];
                if let Some((f, _, _)) = objective_at(&p, &x) {
                    if f <= r.objective_m + 1e-7 {
                        let mut dx = [0.0; 4];
                        for (k, l) in support.iter().enumerate() {
                            dx[l.index()] = x[k] - p.contacts_m[l.index()].x;
                        }
                        assert!(
                            travel(&dx) >= best - 1e-6,
                            "grid point {x:?} travels {} < {best}",
                            travel(&dx)
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn any_knee_margin_keeps_at_least_the_paper_margin() {
    let (mut c, _) = setup();
    for margin in [0.0, 5.0, 10.0, 20.0, 30.0, 40.0, 50.0] {
        c.planner.knee_margin_deg = margin;
        let m = RobotModel::from_config(&c);
        for lift in LegId::ALL {
            // Bounds at the current ankle height (docs/paper.md §4): they contain the paper's box
            // for every margin the config accepts, so the margin is never below the paper's.
            let r = optimise(&nominal_problem(&m, lift, BoundsMode::Kinematic, margin)).unwrap();
            assert!(
                r.mos_m >= 0.09278 - TOL,
                "margin {margin}°, {lift}: MoS {}",
                r.mos_m
            );

            // The whole plan also keeps every support knee `margin` from straight after the
            // leg-mass-aware chassis shift. Up to the default 20° that still beats the paper;
            // beyond, the paper's own contacts would break the margin once the chassis moves
            // (its leg3 ends at a 30° knee), so the plan trades MoS for reach.
            let plan = plan_support(&c, &m, lift, BoundsMode::Kinematic, &m.nominal_angles());
            if margin >= 50.0 {
                // The nominal knee is at 50°: no chassis shift at all keeps every knee at 50°.
                let e = plan.unwrap_err().to_string();
                assert!(e.contains("no reachable x") && e.contains("50°"), "{e}");
                continue;
            }
            let plan = plan.unwrap_or_else(|e| panic!("margin {margin}°, {lift}: {e}"));
            if margin <= 20.0 {
                assert!(
                    plan.optimised.mos_m >= 0.09278 - TOL,
                    "plan, margin {margin}°, {lift}: MoS {}",
                    plan.optimised.mos_m
                );
            } else {
                assert!(
                    plan.optimised.mos_m >= plan.nominal_mos_m - TOL,
                    "plan, margin {margin}°, {lift}: MoS {}",
                    plan.optimised.mos_m
                );
            }
            for l in LegId::ALL.into_iter().filter(|l| *l != lift) {
                let knee = plan.shift.angles[l.index()][2].abs().to_degrees();
                assert!(
                    knee >= margin - 1e-3,
                    "margin {margin}°, {lift}: {l} knee at {knee}° after the shift"
                );
            }
        }
    }
}

/// Dense brute force over the bounds box: the optimiser is never worse than the grid, and no
/// grid point beats it (it is the global optimum).
fn check_against_grid(p: &RedistributionProblem, n: usize) {
    let r = optimise(p).unwrap();
    let support: Vec<LegId> = LegId::ALL.into_iter().filter(|l| *l != p.lifted).collect();
    let axis = |l: LegId| {
        let (lo, hi) = p.x_bounds_m[l.index()];
        (0..=n).map(move |i| lo + (hi - lo) * i as f64 / n as f64)
    };
    let mut grid_min = f64::INFINITY;
    for a in axis(support[0]) {
        for b in axis(support[1]) {
            for c in axis(support[2]) {
                if let Some((f, _, _)) = objective_at(p, &[a, b, c]) {
                    grid_min = grid_min.min(f);
                }
            }
        }
    }
    assert!(grid_min.is_finite(), "no grid point is stable");
    assert!(
        r.objective_m <= grid_min + 1e-6,
        "optimiser {} worse than grid {grid_min}",
        r.objective_m
    );
    assert!(
        grid_min >= r.objective_m - 1e-6,
        "grid {grid_min} beats optimiser {}",
        r.objective_m
    );
    // The reported figures are consistent with the contacts.
    let x: Vec<f64> = support.iter().map(|l| r.contacts_m[l.index()].x).collect();
    let (f, d, mos) = objective_at(p, &[x[0], x[1], x[2]]).unwrap();
    assert!(
        (f - r.objective_m).abs() < 1e-9
            && (d - r.d_pr_m).abs() < 1e-9
            && (mos - r.mos_m).abs() < 1e-9
    );
}

#[test]
fn paper_and_kinematic_optima_beat_a_dense_grid() {
    let (_, m) = setup();
    for lift in LegId::ALL {
        for mode in [BoundsMode::Paper, BoundsMode::Kinematic] {
            check_against_grid(&nominal_problem(&m, lift, mode, 20.0), 100);
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    /// Random contacts, bounds and loads: still the global optimum of the grid.
    #[test]
    fn random_problems_beat_a_grid(
        lift in 0usize..4,
        jitter in proptest::collection::vec(-0.03f64..0.03, 8),
        widths in proptest::collection::vec(0.0f64..0.12, 8),
        loads in proptest::collection::vec(0.5f64..2.0, 4),
    ) {
        let lift = LegId::ALL[lift];
        let base = [(0.156, -0.155), (0.156, 0.155), (-0.156, -0.155), (-0.156, 0.155)];
        let contacts: [Point2<f64>; 4] = std::array::from_fn(|i| Point2::new(base[i].0 + jitter[2 * i], base[i].1 + jitter[2 * i + 1]));
        let bounds: [(f64, f64); 4] = std::array::from_fn(|i| {
            let x = contacts[i].x;
            (x - widths[2 * i], x + widths[2 * i + 1])
        });
        let mut p = RedistributionProblem::equal_loads(lift, contacts, bounds);
        p.loads = [loads[0], loads[1], loads[2], loads[3]];
        check_against_grid(&p, 40);
    }
}

#[test]
fn an_impossible_orientation_is_a_solver_error_not_nan() {
    let (_, m) = setup();
    let mut p = nominal_problem(&m, LegId::Leg1, BoundsMode::Paper, 20.0);
    // The left legs must swap ends: the triangle would turn inside out.
    p.x_bounds_m[LegId::Leg2.index()] = (-0.20, -0.19);
    p.x_bounds_m[LegId::Leg4.index()] = (0.19, 0.20);
    match optimise(&p) {
        Err(RedistributionError::NoStableSupport(legs, e)) => {
            assert_eq!(legs.len(), 3);
            let msg = e.to_string();
            assert!(msg.contains("Infeasible"), "{msg}");
        }
        other => panic!("expected NoStableSupport, got {other:?}"),
    }
}

#[test]
fn bad_input_is_refused() {
    let (_, m) = setup();
    let mut p = nominal_problem(&m, LegId::Leg1, BoundsMode::Paper, 20.0);
    p.contacts_m[1].x = f64::NAN;
    assert!(matches!(
        optimise(&p),
        Err(RedistributionError::BadInput(_))
    ));
    let mut p = nominal_problem(&m, LegId::Leg1, BoundsMode::Paper, 20.0);
    p.x_bounds_m[2] = (0.1, -0.1);
    assert!(matches!(
        optimise(&p),
        Err(RedistributionError::BadInput(_))
    ));
}

#[test]
fn mass_aware_shift_puts_the_whole_robot_cog_over_the_cop() {
    let (c, m) = setup();
    for lift in LegId::ALL {
        let plan = plan_support(&c, &m, lift, BoundsMode::Kinematic, &m.nominal_angles()).unwrap();
        let (cog, _) = m.centre_of_gravity(&plan.shift.angles);
        let cog_ground = plan.shift.shift_m + cog.xy().coords;
        assert!((cog_ground - plan.optimised.cop_m.coords).norm() < 1e-9);
        // Leg masses are not negligible: the shift differs from the paper's chassis-centre shift.
        assert!((plan.shift.shift_m - plan.optimised.cop_m.coords).norm() > 5e-3);
        // With the CoG over the centroid of three contacts, statics gives equal loads.
        assert!(plan.push.max_push_n > 3.0 / c.planner.push_safety_factor);
        let fz: Vec<f64> = plan.push.support_forces_n.iter().map(|f| f.z).collect();
        assert!(fz.iter().all(|f| *f > 0.0), "{fz:?}");
    }
}

#[test]
fn a_support_leg_pressed_against_the_face_is_not_moved_into_it() {
    let (c, m) = setup();
    // Leg1 detected the step; leg2 (front left) presses the same face: it may only stay or back off.
    let nominal = m.nominal_ankles();
    let mut limits = [(f64::NEG_INFINITY, f64::INFINITY); 4];
    limits[LegId::Leg2.index()].1 = nominal[LegId::Leg2.index()].x;
    let free = hwlv_cores::planner::plan_support(
        &c,
        &m,
        LegId::Leg1,
        BoundsMode::Kinematic,
        &m.nominal_angles(),
    )
    .unwrap();
    assert!(
        free.optimised.dx_m[LegId::Leg2.index()] > 1e-3,
        "unconstrained, leg2 would move forward"
    );
    let capped = hwlv_cores::planner::plan_support_with(
        &c,
        &m,
        LegId::Leg1,
        BoundsMode::Kinematic,
        &m.nominal_angles(),
        &limits,
    )
    .unwrap();
    assert!(
        capped.optimised.dx_m[LegId::Leg2.index()] <= 1e-9,
        "{:?}",
        capped.optimised.dx_m
    );
    assert!(
        capped.optimised.mos_m >= 0.09278 - TOL,
        "MoS {}",
        capped.optimised.mos_m
    );
}

/// The posture before the last rear leg's lift on a 0.16 m step: legs 1-3 folded 0.16 m up
/// on the tread (the front legs rolled 0.3 m on, leg 3 0.1 m), leg 4 below at its face.
fn last_rear_leg_posture(m: &RobotModel) -> [hwlv_model::kinematics::JointAngles; 4] {
    let nominal = m.nominal_ankles();
    let ahead = [0.03, 0.03, 0.01, 0.0];
    std::array::from_fn(|i| {
        let mut a = nominal[i];
        if i < 3 {
            a.z += 0.16;
        }
        a.x += ahead[i];
        m.legs[i].inverse(&a, 0.0).unwrap().angles
    })
}

/// The least distance of the support legs' abductions from their limits after the shift, °.
fn least_abduction_room_deg(m: &RobotModel, plan: &hwlv_cores::planner::SupportPlan) -> f64 {
    LegId::ALL
        .into_iter()
        .filter(|l| *l != plan.lifted)
        .map(|l| {
            let lim = m.leg(l).limits[0];
            let q = plan.shift.angles[l.index()][0];
            (q - lim.min_rad).min(lim.max_rad - q).to_degrees()
        })
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn the_chassis_rises_with_the_shift_to_keep_the_abduction_margin() {
    let (c, m) = setup();
    let angles = last_rear_leg_posture(&m);
    let plan = |c: &Config| {
        hwlv_cores::planner::plan_support(c, &m, LegId::Leg4, BoundsMode::Kinematic, &angles)
            .unwrap()
    };
    // Without the margin the shift's sideways part leaves a leg folded on the step within a
    // few degrees of its abduction limit.
    let mut off = c.clone();
    off.planner.abduction_margin_deg = 0.0;
    let level = plan(&off);
    assert_eq!(level.shift.rise_m, 0.0);
    assert!(least_abduction_room_deg(&m, &level) < c.planner.abduction_margin_deg);
    // With it, the chassis rises by the least 5 mm step that keeps every support leg that far
    // inside; the plan is the same otherwise (same legs moved, the CoG over the CoP).
    let risen = plan(&c);
    assert!(risen.shift.rise_m > 0.0 && risen.shift.rise_m <= c.gait.max_raise_m + 1e-12);
    assert_eq!(risen.abduction_margin_deg, c.planner.abduction_margin_deg);
    let room = least_abduction_room_deg(&m, &risen);
    assert!(room >= c.planner.abduction_margin_deg - 1e-9, "{room}°");
    let k = (risen.shift.rise_m / 0.005).round();
    assert!((risen.shift.rise_m - k * 0.005).abs() < 1e-12);
    let (cog, _) = m.centre_of_gravity(&risen.shift.angles);
    assert!((risen.shift.shift_m + cog.xy().coords - risen.optimised.cop_m.coords).norm() < 1e-6);
    // Where no rise up to gait.max_raise_m keeps it, the plan keeps none and stays level.
    let mut low = c.clone();
    low.gait.max_raise_m = 0.0;
    let kept_none = plan(&low);
    assert_eq!(kept_none.shift.rise_m, 0.0);
    assert_eq!(kept_none.abduction_margin_deg, 0.0);
    // At the nominal posture every leg keeps the margin level.
    let nominal = hwlv_cores::planner::plan_support(
        &c,
        &m,
        LegId::Leg4,
        BoundsMode::Kinematic,
        &m.nominal_angles(),
    )
    .unwrap();
    assert_eq!(nominal.shift.rise_m, 0.0);
    assert!(least_abduction_room_deg(&m, &nominal) >= c.planner.abduction_margin_deg);
    // The feasibility check without the rise's search agrees with the plan, either way (a
    // 50° knee margin makes every plan fail).
    let mut stiff = c.clone();
    stiff.planner.knee_margin_deg = 50.0;
    let free = [(f64::NEG_INFINITY, f64::INFINITY); 4];
    for cfg in [&c, &off, &low, &stiff] {
        for (posture, lift) in [(angles, LegId::Leg4), (m.nominal_angles(), LegId::Leg1)] {
            let m = RobotModel::from_config(cfg);
            let k = BoundsMode::Kinematic;
            let full = hwlv_cores::planner::plan_support_with(cfg, &m, lift, k, &posture, &free);
            let feasible =
                hwlv_cores::planner::plan_support_feasible(cfg, &m, lift, k, &posture, &free);
            assert_eq!(feasible, full.is_ok(), "{lift}: {full:?}");
        }
    }
    assert!(!hwlv_cores::planner::plan_support_feasible(
        &stiff,
        &m,
        LegId::Leg1,
        BoundsMode::Kinematic,
        &m.nominal_angles(),
        &free
    ));
}
