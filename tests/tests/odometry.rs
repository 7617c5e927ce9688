//! Wheel odometry on the plant: the wheel's turn over the ground is its encoder plus the turn of
//! the shank it is mounted on, so a braked wheel on a pitching leg rolls, and is counted.
#![allow(clippy::unwrap_used)]

use hwlv_cores::leg_control::LegControl;
use hwlv_cores::sensing::Sensing;
use hwlv_model::{Config, LegId};
use hwlv_protocol as proto;
use hwlv_sim::{Plant, Terrain};

struct Rig {
    plant: Plant,
    sensing: Sensing,
    control: LegControl,
    s: proto::SensingState,
}

impl Rig {
    fn standing() -> Rig {
        let c = Config::default();
        let mut plant = Plant::new(&c, &Terrain::flat(c.terrain.ground_size_m)).unwrap();
        let mut sensing = Sensing::new(&c);
        let s = sensing.step(&plant.sensors());
        let mut rig = Rig {
            plant,
            sensing,
            control: LegControl::new(&c),
            s,
        };
        rig.run(&std::array::from_fn(|_| proto::LegCommand::Brake), 1.0);
        rig
    }

    /// `seconds` of the same commands.
    fn run(&mut self, cmds: &[proto::LegCommand; 4], seconds: f64) {
        let dt = self.plant.time_step_s();
        for _ in 0..(seconds / dt).round() as u64 {
            let t = self.control.step(&self.s, cmds, dt);
            self.plant.set_targets(&t.legs);
            self.plant.step();
            self.s = self.sensing.step(&self.plant.sensors());
        }
    }

    /// Each wheel centre's x in {W} (truth), and its odometry.
    fn wheels(&mut self) -> [(f64, f64); 4] {
        let truth = self.plant.truth();
        std::array::from_fn(|i| {
            (
                truth.legs[i].links[4].position_m[0],
                self.s.legs[i].wheel_travel_m,
            )
        })
    }
}

#[test]
fn a_braked_wheel_on_a_pitching_leg_rolls_and_the_odometry_counts_it() {
    let mut rig = Rig::standing();
    let r = rig.plant.model().wheel_radius_m;
    let before = rig.wheels();
    let encoders: Vec<f64> = rig
        .plant
        .sensors()
        .legs
        .iter()
        .map(|l| l.wheel_angle_rad)
        .collect();
    let shift = proto::LegCommand::ChassisShift {
        delta_world_m: [0.06, 0.0, -0.03],
        max_speed_m_s: 0.02,
    };
    rig.run(&std::array::from_fn(|_| shift.clone()), 5.0);
    rig.run(&std::array::from_fn(|_| proto::LegCommand::Brake), 1.0);
    let after = rig.wheels();
    let sensors = rig.plant.sensors();
    let mut rolled: f64 = 0.0;
    for leg in LegId::ALL {
        let i = leg.index();
        let moved = after[i].0 - before[i].0;
        let counted = after[i].1 - before[i].1;
        let encoder = (sensors.legs[i].wheel_angle_rad - encoders[i]) * r;
        assert!(
            (counted - moved).abs() < 0.002,
            "{leg}: the wheel moved {moved:+.4} m, the odometry says {counted:+.4} m"
        );
        rolled = rolled.max((moved - encoder).abs());
    }
    // The wheels rolled on their braked joints: the encoders alone miss it.
    assert!(
        rolled > 0.004,
        "the braked wheels rolled only {rolled:.4} m"
    );
}
