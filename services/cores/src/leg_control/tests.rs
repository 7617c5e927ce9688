#![allow(clippy::unwrap_used)]
use super::*;

fn sensing(config: &Config) -> proto::SensingState {
    let m = RobotModel::from_config(config);
    let legs = std::array::from_fn(|i| proto::LegSensing {
        force_world_n: [0.0, 0.0, 17.0],
        ankle_platform_m: m.nominal_ankles()[i].coords.into(),
        ankle_world_m: m.nominal_ankles()[i].coords.into(),
        contact: true,
        ..Default::default()
    });
    proto::SensingState {
        header: proto::Header::new(proto::RobotId::new("t").unwrap(), 1, 0),
        legs,
        cop_m: None,
        roll_rad: 0.0,
        pitch_rad: 0.0,
        source_seq: 1,
        drives_holding: false,
    }
}

fn state(seq: u64) -> proto::SensingState {
    let mut s = sensing(&Config::default());
    s.header.seq = seq;
    s
}

fn commands_of(source_seq: u64, wheel_rad_s: f64) -> proto::LegCommands {
    proto::LegCommands {
        header: proto::Header::new(proto::RobotId::new("t").unwrap(), source_seq, 0),
        legs: std::array::from_fn(|_| proto::LegCommand::Drive { wheel_rad_s }),
        source_seq,
    }
}

#[test]
fn each_state_takes_the_commands_of_the_state_before() {
    let mut p = CommandPairing::default();
    p.push_state(state(1));
    assert!(p.answerable().is_none(), "waits until the planner is up");
    p.push_commands(commands_of(1, 1.0));
    // The first state holds: no commands came before it.
    let (s, c) = p.answerable().unwrap();
    assert_eq!((s.header.seq, c), (1, Default::default()));
    p.push_state(state(2));
    p.push_state(state(3));
    let (s, c) = p.answerable().unwrap();
    assert_eq!(s.header.seq, 2);
    assert_eq!(c[0], proto::LegCommand::Drive { wheel_rad_s: 1.0 });
    assert!(
        p.answerable().is_none(),
        "waits for the commands of state 2"
    );
    p.push_commands(commands_of(2, 2.0));
    let (s, c) = p.answerable().unwrap();
    assert_eq!(s.header.seq, 3);
    assert_eq!(c[0], proto::LegCommand::Drive { wheel_rad_s: 2.0 });
    assert!(p.answerable().is_none());
}

#[test]
fn without_the_planner_states_are_answered_at_once_and_the_posture_held() {
    let mut p = CommandPairing::default();
    p.push_state(state(1));
    p.push_commands(commands_of(1, 1.0));
    assert!(p.answer().is_some());
    // The planner is gone: states 2 and 3 are answered without its commands.
    p.push_state(state(2));
    p.push_state(state(3));
    assert_eq!(p.answer_holding().unwrap().header.seq, 2);
    assert_eq!(p.answer_holding().unwrap().header.seq, 3);
    assert!(p.answer_holding().is_none());
    // It is back and answers state 4 first: state 4 holds the posture on (the commands of
    // state 3 will never come), state 5 takes the commands of state 4.
    p.push_state(state(4));
    p.push_commands(commands_of(4, 4.0));
    let (s, c) = p.answer().unwrap();
    assert_eq!((s.header.seq, c), (4, None));
    p.push_state(state(5));
    let (s, c) = p.answer().unwrap();
    assert_eq!(s.header.seq, 5);
    assert_eq!(c.unwrap()[0], proto::LegCommand::Drive { wheel_rad_s: 4.0 });
}

#[test]
fn a_gap_in_the_states_is_not_a_lost_command() {
    // Sequence numbers are the readings': reading 3 was lost before sensing, so there is no
    // state 3 and no commands of it. State 4 takes the commands of state 2, the one
    // answered before it, without waiting for the commands of a state that never was.
    let mut p = CommandPairing::default();
    p.push_state(state(1));
    p.push_commands(commands_of(1, 1.0));
    assert!(p.answerable().is_some());
    p.push_state(state(2));
    p.push_commands(commands_of(2, 2.0));
    assert_eq!(p.answerable().unwrap().0.header.seq, 2);
    p.push_state(state(4));
    let (s, c) = p.answerable().unwrap();
    assert_eq!(s.header.seq, 4);
    assert_eq!(c[0], proto::LegCommand::Drive { wheel_rad_s: 2.0 });
    assert_eq!(p.held(), 0);
}

#[test]
fn a_state_whose_commands_were_lost_holds_the_last_ones() {
    // The planner came up after state 1: its first commands are those of state 2.
    let mut p = CommandPairing::default();
    p.push_state(state(1));
    p.push_state(state(2));
    p.push_commands(commands_of(2, 1.0));
    let (s, c) = p.answerable().unwrap();
    assert_eq!(
        (s.header.seq, c),
        (2, Default::default()),
        "state 1 is skipped"
    );
    // Later, the commands of states 2 and 3 are lost on the way; those of state 4 come.
    let mut p = CommandPairing::default();
    p.push_state(state(1));
    p.push_commands(commands_of(1, 1.0));
    p.answerable().unwrap();
    p.push_state(state(2));
    let (_, c) = p.answerable().unwrap();
    assert_eq!(c[0], proto::LegCommand::Drive { wheel_rad_s: 1.0 });
    p.push_state(state(3));
    p.push_state(state(4));
    p.push_state(state(5));
    assert!(p.answerable().is_none(), "the commands of 2 may still come");
    p.push_commands(commands_of(4, 4.0));
    for seq in [3, 4] {
        let (s, c) = p.answerable().unwrap();
        assert_eq!(s.header.seq, seq);
        assert_eq!(
            c[0],
            proto::LegCommand::Drive { wheel_rad_s: 1.0 },
            "state {seq} holds the commands of state 1"
        );
    }
    let (s, c) = p.answerable().unwrap();
    assert_eq!(s.header.seq, 5);
    assert_eq!(c[0], proto::LegCommand::Drive { wheel_rad_s: 4.0 });
    assert!(p.answerable().is_none());
    assert_eq!(p.held(), 2);
}

#[test]
fn commands_gone_stale_hold_the_posture_until_they_come_again() {
    // 1 kHz states; commands stale after 10 ms.
    let at = |seq: u64| {
        let mut s = state(seq);
        s.header.sim_time_ns = seq * 1_000_000;
        s
    };
    let mut p = CommandPairing::with_stale(0.01);
    p.push_state(at(1));
    p.push_commands(commands_of(1, 1.0));
    p.answer().unwrap();
    p.push_state(at(2));
    assert_eq!(
        p.answer().unwrap().1.unwrap()[0],
        proto::LegCommand::Drive { wheel_rad_s: 1.0 }
    );
    // Lost commands (the commands of 30 come, those of 2..29 never did): the last ones are
    // carried on 10 ms past state 2, the last answered with its own; then the posture holds.
    for seq in 3..=30 {
        p.push_state(at(seq));
    }
    p.push_commands(commands_of(30, 3.0));
    let answers: Vec<_> = std::iter::from_fn(|| p.answer()).collect();
    assert_eq!(answers.len(), 28);
    for (s, c) in &answers {
        let held = s.header.seq <= 12;
        assert_eq!(c.is_some(), held, "state {}: {c:?}", s.header.seq);
    }
    assert_eq!((p.held(), p.stale_holds()), (10, 18));
    // Fresh commands again: state 31 takes those of 30.
    p.push_state(at(31));
    let (s, c) = p.answer().unwrap();
    assert_eq!(s.header.seq, 31);
    assert_eq!(c.unwrap()[0], proto::LegCommand::Drive { wheel_rad_s: 3.0 });

    // In realtime the plant does not wait: a state that waited 10 ms for its commands (newer
    // states came meanwhile, and no newer commands) is answered holding the posture.
    for seq in 32..=42 {
        p.push_state(at(seq));
    }
    assert!(p.answer().is_none(), "state 32 waited 10 ms");
    p.push_state(at(43));
    let (s, c) = p.answer().unwrap();
    assert_eq!((s.header.seq, c), (32, None));
    assert!(p.answer().is_none(), "state 33 has waited 10 ms");
    assert_eq!(p.stale_holds(), 19);
    // Without a bound (the default) the state waits on.
    let mut p = CommandPairing::default();
    p.push_state(at(1));
    p.push_commands(commands_of(1, 1.0));
    p.answer().unwrap();
    for seq in 2..=100 {
        p.push_state(at(seq));
    }
    p.answer().unwrap();
    assert!(p.answer().is_none());
}

#[test]
fn a_barrier_settles_the_commands_that_never_came() {
    let at = |seq: u64| {
        let mut s = state(seq);
        s.header.sim_time_ns = seq * 1_000_000;
        s
    };
    let mut p = CommandPairing::default();
    p.push_state(at(1));
    p.push_commands(commands_of(1, 1.0));
    p.answerable().unwrap();
    // The commands of states 2 and 3 were lost, and no newer ones come (the planner's
    // answer to state 3 is lost too): without a barrier, state 3 would wait.
    p.push_state(at(2));
    p.answerable().unwrap();
    p.push_state(at(3));
    assert!(p.answerable().is_none());
    // A barrier of an older sim time settles nothing here.
    p.settle(2_000_000);
    assert!(p.answerable().is_none());
    p.settle(3_000_000);
    let (s, c) = p.answerable().unwrap();
    assert_eq!(s.header.seq, 3);
    assert_eq!(c[0], proto::LegCommand::Drive { wheel_rad_s: 1.0 }, "held");
    assert_eq!(p.held(), 1);
    // Before the planner is up, a settled state is skipped, not held.
    let mut p = CommandPairing::default();
    p.push_state(at(1));
    p.settle(1_000_000);
    assert!(p.answerable().is_none());
    p.push_state(at(2));
    p.push_commands(commands_of(2, 2.0));
    let (s, c) = p.answerable().unwrap();
    assert_eq!((s.header.seq, c), (2, Default::default()));
}

#[test]
fn hold_keeps_the_nominal_posture() {
    let c = Config::default();
    let mut lc = LegControl::new(&c);
    let t = lc.step(&sensing(&c), &Default::default(), 0.001);
    let m = RobotModel::from_config(&c);
    for i in 0..4 {
        let q = JointAngles::from(t.legs[i].position_rad);
        assert!((q - m.legs[i].nominal).norm() < 1e-9);
        assert_eq!(t.legs[i].wheel, proto::WheelCommand::Brake);
    }
}

#[test]
fn chassis_shift_moves_tips_by_minus_delta_once() {
    let c = Config::default();
    let mut lc = LegControl::new(&c);
    let s = sensing(&c);
    let shift = proto::LegCommand::ChassisShift {
        delta_world_m: [0.0, 0.05, 0.0],
        max_speed_m_s: 0.05,
    };
    let cmd: [proto::LegCommand; 4] = std::array::from_fn(|_| shift.clone());
    for _ in 0..3000 {
        lc.step(&s, &cmd, 0.001);
    }
    let m = RobotModel::from_config(&c);
    let tips = lc.commanded_tips().unwrap();
    for (tip, nominal) in tips.iter().zip(m.nominal_ankles()) {
        let moved = tip - nominal;
        assert!(
            (moved - Vector3::new(0.0, -0.05, 0.0)).norm() < 1e-6,
            "{moved}"
        );
    }
}

#[test]
fn chassis_velocity_moves_tips_against_it_with_wheels_braked() {
    let c = Config::default();
    let mut lc = LegControl::new(&c);
    let s = sensing(&c);
    let v = proto::LegCommand::ChassisVelocity {
        velocity_world_m_s: [0.002, -0.004, 0.0],
    };
    let cmd: [proto::LegCommand; 4] = std::array::from_fn(|_| v.clone());
    for _ in 0..500 {
        let t = lc.step(&s, &cmd, 0.001);
        assert!(t.legs.iter().all(|l| l.wheel == proto::WheelCommand::Brake));
    }
    let m = RobotModel::from_config(&c);
    for (tip, nominal) in lc.commanded_tips().unwrap().iter().zip(m.nominal_ankles()) {
        let moved = tip - nominal;
        assert!(
            (moved - Vector3::new(-0.001, 0.002, 0.0)).norm() < 1e-9,
            "{moved}"
        );
    }
}

#[test]
fn a_wheel_whose_tip_cannot_follow_along_the_ground_is_braked() {
    let c = Config::default();
    let mut lc = LegControl::new(&c);
    let s = sensing(&c);
    // Far ahead of the hip, out of reach: the tip stops at the edge of its workspace.
    let m = RobotModel::from_config(&c);
    let far = m.nominal_ankles()[0] + Vector3::new(1.0, 0.0, 0.0);
    let mut cmd: [proto::LegCommand; 4] = Default::default();
    cmd[0] = proto::LegCommand::TipPosition {
        target_platform_m: far.coords.into(),
        max_speed_m_s: 0.05,
    };
    let mut rolled = 0;
    for _ in 0..20_000 {
        let t = lc.step(&s, &cmd, 0.001);
        if matches!(t.legs[0].wheel, proto::WheelCommand::Velocity { .. }) {
            rolled += 1;
        }
    }
    // It rolled while the tip moved, and brakes once the tip can go no farther.
    assert!(rolled > 0);
    let t = lc.step(&s, &cmd, 0.001);
    assert_eq!(t.legs[0].wheel, proto::WheelCommand::Brake);
    assert!(lc.counts().unreachable > 0);
}

#[test]
fn a_chassis_shift_held_by_the_drives_watchdog_resumes_to_the_same_goal() {
    let c = Config::default();
    let mut lc = LegControl::new(&c);
    let mut s = sensing(&c);
    let shift = proto::LegCommand::ChassisShift {
        delta_world_m: [0.0, 0.05, 0.0],
        max_speed_m_s: 0.05,
    };
    let cmd: [proto::LegCommand; 4] = std::array::from_fn(|_| shift.clone());
    let hold: [proto::LegCommand; 4] = Default::default();
    for _ in 0..500 {
        lc.step(&s, &cmd, 0.001);
    }
    let part = lc.commanded_tips().unwrap();
    // On hold (the planner sends Hold meanwhile): nothing moves, the wheels brake.
    s.drives_holding = true;
    for _ in 0..300 {
        let t = lc.step(&s, &hold, 0.001);
        assert!(t
            .legs
            .iter()
            .all(|l| l.velocity_rad_s == [0.0; 3] && l.wheel == proto::WheelCommand::Brake));
    }
    assert_eq!(lc.commanded_tips().unwrap(), part);
    // Resumed: the same shift goes on to its goal, not a new one from where it stopped.
    s.drives_holding = false;
    for _ in 0..3000 {
        lc.step(&s, &cmd, 0.001);
    }
    let m = RobotModel::from_config(&c);
    for (tip, nominal) in lc.commanded_tips().unwrap().iter().zip(m.nominal_ankles()) {
        let moved = tip - nominal;
        assert!(
            (moved - Vector3::new(0.0, -0.05, 0.0)).norm() < 1e-6,
            "{moved}"
        );
    }
}

/// The wheel rate of leg 3 after 0.4 s of `cmd` (past the rate's slew).
fn rolling_under(cmd: proto::LegCommand) -> f64 {
    let c = Config::default();
    let mut lc = LegControl::new(&c);
    let s = sensing(&c);
    let mut cmds: [proto::LegCommand; 4] = Default::default();
    cmds[2] = cmd;
    let mut t = lc.step(&s, &cmds, 0.001);
    for _ in 0..400 {
        t = lc.step(&s, &cmds, 0.001);
    }
    match t.legs[2].wheel {
        proto::WheelCommand::Velocity { rad_s } => rad_s,
        ref w => panic!("{w:?}"),
    }
}

#[test]
fn a_stance_leg_rolls_its_wheel_by_eq_7_along_the_ground_and_not_along_the_normal() {
    let c = Config::default();
    let m = RobotModel::from_config(&c);
    let mut target = m.nominal_ankles()[2];
    target.x += 0.1;
    // Forward at 0.05 m/s on the ground: forward rolling at v / r_w.
    let rate = rolling_under(proto::LegCommand::TipPosition {
        target_platform_m: target.coords.into(),
        max_speed_m_s: 0.05,
    });
    assert!((rate - 0.05 / c.wheel.radius_m).abs() < 1e-9, "{rate}");
    // Straight down, pressing the ground: nothing to roll (as printed, eq. 7 would drive the
    // wheel along the ground at the tip's speed).
    let rate = rolling_under(proto::LegCommand::TipVelocity {
        velocity_world_m_s: [0.0, 0.0, -0.02],
    });
    assert!(rate.abs() < 1e-9, "{rate}");
}

#[test]
fn republished_states_step_by_zero_and_move_nothing() {
    let c = Config::default();
    let tick = c.sim.time_step_s;
    let mut clock = StateClock::default();
    let mut lc = LegControl::new(&c);
    let drive: [proto::LegCommand; 4] =
        std::array::from_fn(|_| proto::LegCommand::Drive { wheel_rad_s: 2.0 });
    let wheel = |t: &proto::JointTargets| match t.legs[0].wheel {
        proto::WheelCommand::Velocity { rad_s } => rad_s,
        ref w => panic!("{w:?}"),
    };
    // The first state steps by a tick; fifty republications of it (sim time 0) step by 0.
    let s = state(0);
    assert_eq!(clock.dt(0, tick), tick);
    let first = wheel(&lc.step(&s, &drive, tick));
    assert!((first - c.control.wheel_accel_rad_s2 * tick).abs() < 1e-12);
    for k in 1..=50 {
        let dt = clock.dt(0, tick);
        assert_eq!(dt, 0.0);
        assert_eq!(wheel(&lc.step(&state(k), &drive, dt)), first);
    }
    // Sim time runs again: the next tick steps by a tick; an older state by zero.
    assert!((clock.dt(1_000_000, tick) - 0.001).abs() < 1e-15);
    assert_eq!(clock.dt(500_000, tick), 0.0);
    assert!((clock.dt(2_000_000, tick) - 0.001).abs() < 1e-15);
}

#[test]
fn hybrid_force_law_is_eq_11() {
    let c = Config::default();
    let mut lc = LegControl::new(&c);
    let mut s = sensing(&c);
    s.legs[0].force_world_n = [-1.0, 0.0, 5.0];
    let mut cmds: [proto::LegCommand; 4] = Default::default();
    cmds[0] = proto::LegCommand::HybridForce {
        force_x_desired_n: -3.0,
        kp_m_s_per_n: 0.01,
        velocity_z_m_s: 0.02,
    };
    let before = lc.step(&s, &Default::default(), 0.001);
    let _ = before;
    let tip0 = lc.commanded_tips().unwrap()[0];
    lc.step(&s, &cmds, 0.001);
    let tip1 = lc.commanded_tips().unwrap()[0];
    let v = (tip1 - tip0) / 0.001;
    // v_x = 0.01 (−3 − (−1)) = −0.02 m/s (back, less push), v_z = +0.02 m/s.
    assert!(
        (v.x + 0.02).abs() < 1e-9 && (v.z - 0.02).abs() < 1e-9 && v.y.abs() < 1e-12,
        "{v}"
    );
}

#[test]
fn non_finite_commands_are_refused() {
    let c = Config::default();
    let mut lc = LegControl::new(&c);
    let mut cmds: [proto::LegCommand; 4] = Default::default();
    cmds[1] = proto::LegCommand::TipVelocity {
        velocity_world_m_s: [f64::NAN, 0.0, 0.0],
    };
    let t = lc.step(&sensing(&c), &cmds, 0.001);
    assert_eq!(lc.counts().refused, 1);
    assert!(t
        .legs
        .iter()
        .all(|l| l.position_rad.iter().all(|q| q.is_finite())));
}
