//! The logger's recording: the Rerun [`Recorder`] as the logger core's [`RecordSink`], opened
//! with the robot's shapes (from the robot model, the geometry's one place) and the terrain.

use std::collections::BTreeMap;

use hwlv_cores::logger::{Logger, RecordSink};
use hwlv_model::Config;
use hwlv_protocol as proto;
use hwlv_sim::Terrain;
use hwlv_viewer::{
    Layout, RecordError, Recorder, RecorderOptions, RobotScene, Sink, TerrainBox, WheelVisual,
};

/// The logger core writing into a Rerun recording.
pub type RecordingLogger = Logger<Recording>;

/// A Rerun recording of one robot, as the logger core writes it.
pub struct Recording(pub Recorder);

impl RecordSink for Recording {
    type Error = RecordError;
    fn truth(&mut self, t: &proto::GroundTruth) {
        self.0.truth(t)
    }
    fn readings(&mut self, r: &proto::SensorReadings) {
        self.0.readings(r)
    }
    fn sensing(&mut self, s: &proto::SensingState) {
        self.0.sensing(s)
    }
    fn status(&mut self, s: &proto::PlannerStatus) -> Result<(), RecordError> {
        self.0.status(s)
    }
    fn batch_full(&self) -> bool {
        self.0.batch_full()
    }
    fn counts(
        &mut self,
        sim_time_ns: u64,
        received: &BTreeMap<String, u64>,
        refused: u64,
    ) -> Result<(), RecordError> {
        self.0.counts(sim_time_ns, received, refused)
    }
    fn flush(&mut self) -> Result<(), RecordError> {
        self.0.flush()
    }
    fn finish(self) -> Result<(), RecordError> {
        self.0.finish()
    }
}

/// The robot's shapes for the recording, from the robot model (the geometry's one place).
pub fn robot_scene(config: &Config) -> RobotScene {
    let model = hwlv_model::RobotModel::from_config(config);
    let q0 = model.nominal_angles();
    let link_segments_m = hwlv_model::LegId::ALL.map(|leg| {
        let j = model.leg_joints(leg, &q0[leg.index()]);
        // The shank is drawn to the prismatic joint (it carries the sensor's torsion arm); the
        // sensor link is the slider, from there to the ankle.
        let v = |from: &nalgebra::Point3<f64>, to: &nalgebra::Point3<f64>| {
            let d = to - from;
            [d.x, d.y, d.z]
        };
        [
            v(&j.hip, &j.frame2),
            v(&j.frame2, &j.knee),
            v(&j.knee, &j.slider_top),
            v(&j.slider_top, &j.ankle),
        ]
    });
    let h = model.chassis_size_m / 2.0;
    RobotScene {
        chassis_half_m: [h.x, h.y, h.z],
        link_radius_m: config.sim.link_radius_m,
        link_segments_m,
        // The wheel is drawn as the wheel it is, whichever collision shape the plant gives it
        // (`wheel.shape = "ball"` is a contact model, not a ball on the robot).
        wheel: WheelVisual::Cylinder {
            radius_m: model.wheel_radius_m,
            width_m: model.wheel_width_m,
        },
    }
}

/// The terrain as boxes: the ground slab and each step.
pub fn terrain_boxes(terrain: &Terrain) -> Vec<TerrainBox> {
    let [gx, gy] = terrain.ground_size_m;
    let t = hwlv_sim::terrain::GROUND_THICKNESS_M;
    let mut out = vec![TerrainBox {
        centre_m: [0.0, 0.0, -t / 2.0],
        half_size_m: [gx / 2.0, gy / 2.0, t / 2.0],
    }];
    for s in &terrain.steps {
        out.push(TerrainBox {
            centre_m: [s.start_x_m + s.length_m / 2.0, 0.0, s.height_m / 2.0],
            half_size_m: [s.length_m / 2.0, gy / 2.0, s.height_m / 2.0],
        });
    }
    out
}

/// Opens a recording of `config`'s robot on `terrain` into `sinks`, with its static scene.
pub fn open_recorder(
    config: &Config,
    robot: &proto::RobotId,
    terrain: &Terrain,
    sinks: &[Sink],
) -> Result<Recording, RecordError> {
    let recorder = Recorder::new(
        sinks,
        Layout::new(robot.clone()),
        RecorderOptions {
            tick_ns: (config.sim.time_step_s * 1e9).round() as u64,
            scene_every_ticks: config.logger.scene_every_ticks,
            batch_ticks: config.logger.batch_ticks,
            force_arrow_m_per_n: config.logger.force_arrow_m_per_n,
        },
    )?;
    recorder.log_scene(&robot_scene(config), &terrain_boxes(terrain))?;
    Ok(Recording(recorder))
}
