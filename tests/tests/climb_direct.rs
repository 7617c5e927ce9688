//! The gait in one direct loop of the cores (no transport): plant → sensing → planner → leg
//! control → plant, on a step whose height no core is told. Outcomes are judged on ground truth.
#![allow(clippy::unwrap_used)]

use hwlv_model::{Config, LegId};
use hwlv_protocol::Phase;
use hwlv_shells::direct::{run_direct, DirectRun};
use hwlv_sim::Terrain;

/// The robot starts with its front wheels `distance` before the face of a `height` step.
fn climb(config: &Config, height: f64, distance: f64, seconds: f64) -> DirectRun {
    let terrain = Terrain::step_ahead(config, height, distance);
    run_direct(config, config, &terrain, seconds, 10.0).unwrap()
}

/// Everything the issue asks of a successful climb, on ground truth.
fn assert_climbed(c: &Config, run: &DirectRun, height: f64) {
    let r = &run.report;
    assert_eq!(
        r.failure(true),
        None,
        "{height} m: events {:?}",
        run.planner.events()
    );
    assert_eq!(r.legs_climbed, 4);
    // The paper's events, in the order of the sequence, for every leg.
    let events: Vec<&str> = r.phases.iter().map(|p| p.event.as_str()).collect();
    for leg in LegId::ALL {
        let name = leg.to_string();
        let of_leg: Vec<&hwlv_shells::report::PhaseRecord> =
            r.phases.iter().filter(|p| p.leg == Some(leg)).collect();
        let first = |phase: Phase| {
            of_leg
                .iter()
                .position(|p| p.phase == phase)
                .unwrap_or_else(|| panic!("{name}: no {phase}; {events:?}"))
        };
        let order = [
            Phase::StepDetected,
            Phase::RelocatingSupport,
            Phase::ConfirmUnloaded,
            Phase::ShiftingChassis,
            Phase::Climbing,
            Phase::EndOfStep,
            Phase::Touchdown,
            Phase::Reloading,
        ]
        .map(first);
        assert!(order.windows(2).all(|w| w[0] < w[1]), "{name}: {order:?}");
        // Detected at F_x below −5 N, unloaded to about minus the hanging wheel. A leg that
        // pressed the face when the robot stopped for the leg before (noted at half the
        // threshold, while braked) climbs next without driving on into the face.
        let detected = &of_leg[order[0]].event;
        let threshold = if detected.contains("at the face since the last stop") {
            0.5 * c.detection.force_x_threshold_n
        } else {
            c.detection.force_x_threshold_n
        };
        let fx: f64 = detected
            .split("F_x = ")
            .nth(1)
            .and_then(|t| t.split(' ').next())
            .unwrap()
            .parse()
            .unwrap();
        assert!(fx < -threshold, "{detected}");
        let unloaded = &of_leg[order[3]].event;
        assert!(unloaded.contains("unloaded: F_z = -"), "{unloaded}");
    }
    // The robot measured the height with its own legs: within 5 mm (each leg's rise over the
    // three support wheels, which stay put, from its lift to its touchdown, in {W} axes; 1 mm
    // in the sweeps. Measured in {P} it read up to 1.6 cm high once the chassis pitched).
    for h in run.planner.measured_step_heights_m() {
        assert!(
            (h - height).abs() < 0.005,
            "{height} m step measured as {h}"
        );
    }
    // On three legs the whole robot's centre of mass kept the configured margin (ground truth).
    let m = r.metrics;
    assert!(m.three_leg_ticks > 1000, "{m:?}");
    let mos = m.min_mos_m.unwrap();
    assert!(mos >= c.planner.min_mos_m, "{height} m: MoS {mos}");
    // The three support loads, once the chassis stands over the planned CoP: within ±10% of
    // equal shares (eq. 9's aim, held by the CoG hold and the sideways relief).
    let imbalance = m.max_load_imbalance.unwrap();
    assert!(imbalance <= 0.10, "{height} m: load imbalance {imbalance}");
    // No link but a wheel presses the terrain for more than 2% of the ticks (the chassis never
    // does: it would not stand on its wheels). The planner keeps the links of the legs below the
    // step `gait.edge_clearance_m` from its edge; the last rear leg's shank still touches it for
    // about 2.5-3 s of a 0.14-0.16 m climb, lifted while the chassis shifts over it (its knee,
    // ahead of the wheel, passes over the edge).
    assert!(
        m.non_wheel_contact_ticks * 50 < r.ticks,
        "{height} m: links touched the terrain on {} of {} ticks",
        m.non_wheel_contact_ticks,
        r.ticks
    );
    // All four wheels on the tread, the chassis level at its nominal height over it.
    let t = run.plant.truth();
    for leg in LegId::ALL {
        let contact = t.legs[leg.index()].contact.as_ref().expect("on the step");
        assert!(
            (contact.point_m[2] - height).abs() < 0.005,
            "{leg}: {:?}",
            contact.point_m
        );
    }
    let start_height = 0.315;
    let z = t.chassis.position_m[2] - height;
    assert!(
        (z - start_height).abs() < 0.02,
        "chassis {z} m over the tread"
    );
}

#[test]
fn all_four_legs_climb_an_unknown_step_of_0_08_m() {
    let c = Config::default();
    let run = climb(&c, 0.08, 0.3, 250.0);
    assert_climbed(&c, &run, 0.08);
}

#[test]
fn all_four_legs_climb_an_unknown_step_of_0_04_m() {
    let c = Config::default();
    let run = climb(&c, 0.04, 0.3, 250.0);
    assert_climbed(&c, &run, 0.04);
}

#[test]
fn all_four_legs_climb_an_unknown_step_of_0_16_m() {
    let c = Config::default();
    let run = climb(&c, 0.16, 0.3, 300.0);
    assert_climbed(&c, &run, 0.16);
}

#[test]
fn all_four_legs_climb_an_unknown_step_of_0_12_m_from_another_distance() {
    let c = Config::default();
    let run = climb(&c, 0.12, 0.5, 250.0);
    assert_climbed(&c, &run, 0.12);
}

#[test]
fn all_four_legs_climb_an_unknown_step_of_0_16_m_from_another_distance() {
    // From 0.5 m the first front leg climbs with the robot yawed 4.6°, and the second front
    // leg's phase leaves the leg on the step 0.6° from its abduction stop after the shift: the
    // CoG hold has least room here (9.2%; 10.0% with gait.trim_abduction_margin_deg = 3).
    let c = Config::default();
    let run = climb(&c, 0.16, 0.5, 300.0);
    assert_climbed(&c, &run, 0.16);
}

#[test]
fn the_sideways_relief_levels_the_support_loads() {
    // The 0.12 m climb with the sideways relief (the default) and without: without it the feet
    // on the step and below it carry sideways forces of 10-30 N against each other, whose roll
    // couple takes a support load a fifth off its third (7.8% against 21.6%; at 0.14 m 43%,
    // at 0.16 m the climb then fails).
    levels_the_loads(0.12, 250.0, |c| c.gait.relief_gain_m_per_n_s = 0.0);
}

#[test]
fn the_cog_hold_levels_the_support_loads() {
    // The same 0.04 m climb with the CoG hold (the default) and without: without it the centre
    // of gravity drifts with the free leg's travel by a centimetre or two either side of the
    // triangle's centroid.
    levels_the_loads(0.04, 250.0, |c| c.gait.cog_hold_gain_per_s = 0.0);
}

/// The same climb of `height` with the default configuration and with `turn_off` applied to
/// it: with the default it must pass every check of a climb, without get all four legs up,
/// and its largest support-load deviation from W/3 be more than 5 points lower.
fn levels_the_loads(height: f64, seconds: f64, turn_off: impl FnOnce(&mut Config)) {
    let on = Config::default();
    let mut off = on.clone();
    turn_off(&mut off);
    let with = climb(&on, height, 0.3, seconds);
    let without = climb(&off, height, 0.3, seconds);
    assert_climbed(&on, &with, height);
    assert_eq!(without.report.failure(true), None);
    assert_eq!(without.report.legs_climbed, 4);
    let worst = |r: &DirectRun| r.report.metrics.max_load_imbalance.unwrap();
    let (a, b) = (worst(&with), worst(&without));
    assert!(a < b - 0.05, "{height} m: {a:.3} with, {b:.3} without");
}

#[test]
fn flat_ground_drives_the_distance_and_reports_no_step() {
    let c = Config::default();
    let run = climb(&c, 0.0, 0.3, 40.0);
    assert_eq!(run.report.final_phase, Phase::Done);
    assert_eq!(run.report.legs_climbed, 0);
    assert_eq!(run.report.failure(false), None);
    assert!(run
        .report
        .phases
        .last()
        .unwrap()
        .event
        .contains("without finding a step"));
    // It drove the configured distance (ground truth, for the test).
    let x = run.plant.truth().chassis.position_m[0];
    assert!(
        (x - c.gait.max_drive_distance_m).abs() < 0.05,
        "chassis at x = {x}"
    );
}

/// The climb failed safe for `why`: it held three legs with margin while it tried and to its
/// end, and after the failure the robot still stands on at least `wheels` wheels, the chassis
/// level and clear of the terrain.
fn assert_failed_safe(c: &Config, run: &DirectRun, why: &str, wheels: usize) {
    assert_eq!(run.report.final_phase, Phase::Failed);
    let failure = run.report.failure(true).unwrap();
    assert!(failure.contains(why), "{failure}");
    assert!(run.report.metrics.min_mos_m.unwrap() >= c.planner.min_mos_m);
    let t = run.plant.truth();
    // Standing: at most as low as a touchdown lowers it on purpose (gait.max_lower_m below its
    // nominal 0.315 m), and 1 cm more for the legs' sag.
    assert!(
        t.chassis.position_m[2] > 0.315 - c.gait.max_lower_m - 0.01,
        "the chassis stands: {:?}",
        t.chassis.position_m
    );
    let [x, y, _, _] = t.chassis.orientation_xyzw;
    assert!(
        x.abs() < 0.05 && y.abs() < 0.05,
        "the chassis tilts: {:?}",
        t.chassis
    );
    let parts = run.plant.terrain_contact_parts();
    assert!(
        !parts.iter().any(|p| p.contains("chassis")),
        "the chassis on the terrain: {parts:?}"
    );
    let down = LegId::ALL
        .iter()
        .filter(|l| t.legs[l.index()].contact.is_some())
        .count();
    assert!(
        down >= wheels,
        "{down} wheels on the ground; events {:?}",
        run.planner.events()
    );
}

#[test]
fn a_step_too_high_is_refused_in_a_stable_stance() {
    let c = Config::default();
    let run = climb(&c, 0.30, 0.3, 60.0);
    assert_failed_safe(&c, &run, "higher than the leg can climb", 4);
    assert_eq!(run.plant.truth().terrain_contacts, 0);
}

/// At 0.18 m (2.25 wheel diameters), beyond what the gait is built for, the climb goes as far
/// as it safely can and stops: both front legs climb, and as the first rear leg lowers onto the
/// tread the stability guard finds a support leg without load and ends the climb. The outcome
/// at this height moves with any change of the gait; the test holds that it fails safe, on four
/// wheels, with its reason, and never falls.
#[test]
fn a_step_of_0_18_m_fails_safe() {
    let c = Config::default();
    let run = climb(&c, 0.18, 0.3, 150.0);
    assert_failed_safe(&c, &run, "", 4);
    assert_eq!(run.report.metrics.fall, None);
    assert!(run.report.legs_climbed < 4);
}
