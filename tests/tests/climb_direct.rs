//! The gait in one direct loop of the cores (no transport): plant → sensing → planner → leg
//! control → plant, on a step whose height no core is told.
#![allow(clippy::unwrap_used)]

use hwlv_protocol::Phase;
use hwlv_services::leg_control::LegControl;
use hwlv_services::planner::GaitPlanner;
use hwlv_services::sensing::Sensing;
use hwlv_sim::{Config, LegId, Plant, Terrain};

/// Runs the loop until the planner finishes, `stop_at` is entered, or `seconds` pass.
fn run(
    height: f64,
    seconds: f64,
    stop_at: Option<Phase>,
) -> (GaitPlanner, Plant, Vec<hwlv_protocol::SensingState>) {
    let c = Config::default();
    let mut plant = Plant::new(
        &c,
        &Terrain::with_step(c.terrain.ground_size_m, 0.5, height, 2.0),
    )
    .unwrap();
    let mut sensing = Sensing::new(&c);
    let mut planner = GaitPlanner::new(&c).unwrap();
    let mut control = LegControl::new(&c);
    let dt = plant.time_step_s();
    let mut at_events = Vec::new();
    // After the planner finishes, keep the loop running for a while: what it holds must hold.
    let mut linger = (6.0 / dt) as u64;
    for _ in 0..(seconds / dt) as u64 {
        let s = sensing.step(&plant.sensors());
        let before = planner.phase();
        let (cmds, _status) = planner.step(&s);
        if planner.phase() != before {
            at_events.push(s.clone());
        }
        let t = control.step(&s, &cmds, dt);
        plant.set_targets(&t.legs);
        plant.step();
        if stop_at.is_some_and(|p| planner.phase() == p) {
            break;
        }
        if planner.finished() {
            linger -= 1;
            if linger == 0 {
                break;
            }
        }
    }
    (planner, plant, at_events)
}

#[test]
fn the_paper_events_appear_in_order_up_to_the_climb() {
    let (planner, plant, _) = run(0.08, 20.0, Some(Phase::Climbing));
    let phases: Vec<Phase> = planner.events().iter().map(|e| e.phase).collect();
    assert_eq!(
        phases,
        vec![
            Phase::Driving,
            Phase::StepDetected,
            Phase::Redistributing,
            Phase::RelocatingSupport,
            Phase::ConfirmUnloaded,
            Phase::ShiftingChassis,
            Phase::Climbing
        ],
        "{:?}",
        planner.events()
    );
    // Detected by force on a front leg, then unloaded to minus its hanging weight.
    let detected = &planner.events()[1];
    assert!(detected.leg.is_some_and(|l| l.is_front()), "{detected:?}");
    let unloaded = &planner.events()[5];
    assert!(unloaded.note.contains("unloaded"), "{unloaded:?}");
    // Ground truth (the test's only): the free wheel is off the ground, the robot has not fallen
    // and nothing but wheels touches the terrain.
    let t = plant.truth();
    let free = detected.leg.unwrap();
    assert!(
        t.legs[free.index()].contact.is_none()
            || t.legs[free.index()].contact.as_ref().unwrap().point_m[0] > 0.49
    );
    assert!(
        t.chassis.position_m[2] > 0.28,
        "chassis at {:?}",
        t.chassis.position_m
    );
    assert_eq!(t.terrain_contacts, 0);
    for leg in LegId::ALL.into_iter().filter(|l| *l != free) {
        assert!(t.legs[leg.index()].contact.is_some(), "{leg} carries load");
    }
}

#[test]
fn both_front_legs_climb_a_step_they_measure_themselves() {
    let (planner, plant, _) = run(0.08, 54.0, None);
    assert!(
        planner.legs_climbed() >= 2,
        "{:?}; events {:?}",
        planner.failure(),
        planner.events()
    );
    // The robot learned the height from its own legs (the terrain's 0.08 m is the test's only).
    let heights = planner.measured_step_heights_m();
    assert!(heights.len() >= 2, "{heights:?}");
    for h in &heights[..2] {
        assert!((h - 0.08).abs() < 0.015, "measured {h} m");
    }
    let t = plant.truth();
    for leg in [LegId::Leg1, LegId::Leg2] {
        let c = t.legs[leg.index()]
            .contact
            .as_ref()
            .expect("front wheels stand on the step");
        assert!(
            (c.point_m[2] - 0.08).abs() < 0.005 && c.point_m[0] > 0.5,
            "{leg}: {:?}",
            c.point_m
        );
    }
    assert_eq!(t.terrain_contacts, 0, "only wheels touch the terrain");
}

#[test]
fn flat_ground_drives_the_distance_and_reports_no_step() {
    let c = Config::default();
    let (planner, plant, _) = run(0.0, 40.0, None);
    assert_eq!(planner.phase(), Phase::Done, "{:?}", planner.events());
    assert_eq!(planner.legs_climbed(), 0);
    assert!(planner
        .events()
        .last()
        .unwrap()
        .note
        .contains("without finding a step"));
    // It drove the configured distance (ground truth, for the test).
    let x = plant.truth().chassis.position_m[0];
    assert!(
        (x - c.gait.max_drive_distance_m).abs() < 0.05,
        "chassis at x = {x}"
    );
}

#[test]
fn a_step_too_high_is_refused_in_a_stable_stance() {
    let (planner, plant, _) = run(0.30, 40.0, None);
    assert_eq!(planner.phase(), Phase::Failed, "{:?}", planner.events());
    let why = planner.failure().unwrap();
    assert!(why.contains("higher than the leg can climb"), "{why}");
    // Six seconds later: the free leg is back on the ground, the robot stands on four wheels.
    let t = plant.truth();
    assert!(
        t.chassis.position_m[2] > 0.28,
        "the chassis stands: {:?}",
        t.chassis.position_m
    );
    assert_eq!(t.terrain_contacts, 0);
    for leg in LegId::ALL {
        assert!(
            t.legs[leg.index()].contact.is_some(),
            "{leg} on the ground; events {:?}; wheel {}",
            planner.events(),
            plant.wheel_centre(leg)
        );
    }
}

#[test]
#[ignore = "step 3 in progress: braked wheels slip a little in every chassis shift, the chassis yaw (which no sensor sees) builds up to about 10° over the two front climbs, and the rear leg then meets the face at an angle, pressed too hard to unload (see the closing note of this session)"]
fn all_four_legs_climb_an_unknown_step() {
    for height in [0.04, 0.08, 0.12, 0.16] {
        let (planner, _, _) = run(height, 200.0, None);
        assert_eq!(
            planner.phase(),
            Phase::Done,
            "{height} m: {:?}",
            planner.failure()
        );
        assert_eq!(planner.legs_climbed(), 4);
    }
}
