//! The logger core: every frame of the robot's log batches (each publisher's frames, as sent on
//! its stream, gathered on `hwlv/<robot>/<stream>/log`: `log_batch`) is decoded, checked (this
//! protocol, this robot, the kind its stream carries, fresh by sequence number per stream),
//! counted per stream, and handed to the Rerun [`Recorder`]. The shell in `distributed` feeds it
//! from one zenoh subscriber to `hwlv/<robot>/*/*/log`.
//!
//! Writing is batched: every `logger.batch_ticks` ticks of ground truth the recorder sends its
//! columns and the counts so far, and waits until the file has them. A SIGKILL loses at most
//! that batch; SIGINT and SIGTERM flush and close the file.

use std::collections::BTreeMap;

use hwlv_protocol as proto;
use hwlv_sim::{Config, Terrain};
use hwlv_viewer::{
    Layout, RecordError, Recorder, RecorderOptions, RobotScene, Sink, TerrainBox, WheelVisual,
};

/// What the logger received per stream: messages accepted for this robot, payloads it refused
/// (not a frame of this protocol version, another robot, or a kind its key does not carry),
/// and messages dropped as stale or duplicate.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct LoggerCounts {
    pub received: BTreeMap<String, u64>,
    pub refused: u64,
    pub dropped: u64,
}

impl LoggerCounts {
    /// Messages received on one stream.
    pub fn of(&self, stream: proto::Stream) -> u64 {
        self.received.get(stream.suffix()).copied().unwrap_or(0)
    }
}

/// The robot's shapes for the recording, from the robot model (the geometry's one place).
pub fn robot_scene(config: &Config) -> RobotScene {
    let model = hwlv_sim::RobotModel::from_config(config);
    let q0 = model.nominal_angles();
    let link_segments_m = hwlv_sim::LegId::ALL.map(|leg| {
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
) -> Result<Recorder, RecordError> {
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
    Ok(recorder)
}

/// The logger core.
pub struct Logger {
    inbox: crate::inbox::Inbox,
    counts: LoggerCounts,
    recorder: Option<Recorder>,
    /// The first write error; recording stops there, counting goes on.
    error: Option<RecordError>,
    last_sim_time_ns: u64,
    /// Log batches refused whole (also counted in `counts.refused`).
    batches_refused: u64,
}

impl Logger {
    /// A logger that counts, and records when given a recorder.
    pub fn new(robot: proto::RobotId, recorder: Option<Recorder>) -> Logger {
        Logger {
            inbox: crate::inbox::Inbox::new("logger", &robot),
            counts: LoggerCounts::default(),
            recorder,
            error: None,
            last_sim_time_ns: 0,
            batches_refused: 0,
        }
    }

    /// The robot it records.
    pub fn robot(&self) -> &proto::RobotId {
        self.inbox.robot()
    }

    /// What was counted so far.
    pub fn counts(&self) -> &LoggerCounts {
        &self.counts
    }

    /// One log batch received on `key` (a stream's [log key](proto::Stream::log_key)): each
    /// of its frames as if received on the stream's own key, in order. A batch that is not one
    /// (malformed, or on a key that is no stream's log key of this robot) is refused whole,
    /// counted once, and the first is reported.
    pub fn on_batch(&mut self, key: &str, bytes: &[u8]) {
        let stream = match proto::Stream::parse_log_key(key) {
            Some((robot, stream)) if &robot == self.robot() => stream,
            _ => {
                let why = format!("{key} is no log key of {}", self.robot());
                self.refuse_batch(|| why);
                return;
            }
        };
        match proto::batch_frames(bytes) {
            Ok(frames) => {
                for frame in frames {
                    self.on_frame(stream, frame);
                }
            }
            Err(e) => self.refuse_batch(|| format!("{key}: {e}")),
        }
    }

    fn refuse_batch(&mut self, why: impl FnOnce() -> String) {
        if self.batches_refused == 0 {
            eprintln!(
                "logger: refused a log batch ({}); later ones are only counted",
                why()
            );
        }
        self.batches_refused += 1;
        self.counts.refused += 1;
    }

    /// One payload received on `key`. Keys of the robot that are no stream of the protocol
    /// (liveliness tokens, say) are ignored.
    pub fn on_payload(&mut self, key: &str, bytes: &[u8]) {
        if let Some(&stream) = proto::Stream::ALL
            .iter()
            .find(|s| key.ends_with(s.suffix()))
        {
            self.on_frame(stream, bytes);
        }
    }

    /// One frame of `stream`.
    fn on_frame(&mut self, stream: proto::Stream, bytes: &[u8]) {
        let msg = match self.inbox.receive(stream, bytes) {
            crate::inbox::Received::Fresh(m) => m,
            crate::inbox::Received::Refused => {
                self.counts.refused += 1;
                return;
            }
            // The lockstep clock's machinery, no data.
            crate::inbox::Received::Barrier(_) => return,
            crate::inbox::Received::Dropped => {
                self.counts.dropped += 1;
                return;
            }
        };
        *self
            .counts
            .received
            .entry(stream.suffix().to_string())
            .or_default() += 1;
        self.last_sim_time_ns = self.last_sim_time_ns.max(msg.header().sim_time_ns);
        if self.error.is_some() {
            return;
        }
        if let Err(e) = self.record(&msg) {
            self.error = Some(e);
        }
    }

    fn record(&mut self, msg: &proto::Message) -> Result<(), RecordError> {
        let Some(rec) = self.recorder.as_mut() else {
            return Ok(());
        };
        match msg {
            proto::Message::GroundTruth(t) => {
                rec.truth(t);
                if rec.batch_full() {
                    rec.counts(
                        self.last_sim_time_ns,
                        &self.counts.received,
                        self.counts.refused + self.counts.dropped,
                    )?;
                    rec.flush()?;
                }
            }
            proto::Message::SensorReadings(r) => rec.readings(r),
            proto::Message::SensingState(s) => rec.sensing(s),
            proto::Message::PlannerStatus(s) => rec.status(s)?,
            // Joint targets and leg commands are counted; the plots show their effects.
            proto::Message::JointTargets(_)
            | proto::Message::LegCommands(_)
            | proto::Message::Barrier(_) => {}
        }
        Ok(())
    }

    /// Writes the final counts, flushes and closes the recording. Returns the counts, or the
    /// first write error.
    pub fn finish(mut self) -> Result<LoggerCounts, RecordError> {
        if let Some(e) = self.error.take() {
            return Err(e);
        }
        if let Some(mut rec) = self.recorder.take() {
            rec.counts(
                self.last_sim_time_ns,
                &self.counts.received,
                self.counts.refused + self.counts.dropped,
            )?;
            rec.finish()?;
        }
        Ok(self.counts)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// A planner status of `robot`, number `seq`, encoded.
    fn status_frame(robot: &proto::RobotId, seq: u64) -> Vec<u8> {
        proto::encode(&proto::Message::PlannerStatus(proto::PlannerStatus {
            header: proto::Header::new(robot.clone(), seq, seq * 1_000_000),
            phase: proto::Phase::Driving,
            lifted_leg: None,
            legs_climbed: 0,
            support_polygon_m: vec![],
            target_cop_m: None,
            measured_cop_m: None,
            mos_m: None,
            event: None,
        }))
    }

    #[test]
    fn counts_refuses_and_drops() {
        let robot = proto::RobotId::new("hwlv1").unwrap();
        let mut logger = Logger::new(robot.clone(), None);
        let status = |seq| status_frame(&robot, seq);
        let key = proto::Stream::PlannerStatus.key(&robot);
        logger.on_payload(&key, &status(1));
        logger.on_payload(&key, &status(2));
        logger.on_payload(&key, &status(2)); // duplicate
        logger.on_payload(&key, &status(1)); // stale
        logger.on_payload(&key, b"not a frame");
        // A status on the truth key is not what that key carries.
        logger.on_payload(&proto::Stream::PlantTruth.key(&robot), &status(3));
        logger.on_payload("hwlv/hwlv1/alive/planner", b"");
        let c = logger.finish().unwrap();
        assert_eq!(c.of(proto::Stream::PlannerStatus), 2);
        assert_eq!(c.dropped, 2);
        assert_eq!(c.refused, 2);
    }

    #[test]
    fn a_log_batch_counts_as_its_frames_sent_one_by_one() {
        let robot = proto::RobotId::new("hwlv1").unwrap();
        let barrier = |seq| {
            proto::encode(&proto::Message::Barrier(proto::Barrier {
                header: proto::Header::new(robot.clone(), seq, seq * 1_000_000),
            }))
        };
        let status = |seq| status_frame(&robot, seq);
        let mut w = proto::LogBatchWriter::new();
        for f in [
            status(1),
            status(2),
            status(2),
            b"corrupt".to_vec(),
            status(3),
        ] {
            w.push(&f);
        }
        let batch = w.take().unwrap();
        let key = proto::Stream::PlannerStatus.log_key(&robot);
        let mut logger = Logger::new(robot.clone(), None);
        logger.on_batch(&key, &batch);
        // A malformed batch, one of another robot and one on a stream's own key: refused whole.
        logger.on_batch(&key, &batch[..batch.len() - 1]);
        let other = proto::RobotId::new("hwlv2").unwrap();
        logger.on_batch(&proto::Stream::PlannerStatus.log_key(&other), &batch);
        logger.on_batch(&proto::Stream::PlannerStatus.key(&robot), &batch);
        // A barrier has no business in a log: refused, as on any key but the loop's.
        w.push(&barrier(4));
        logger.on_batch(&key, &w.take().unwrap());
        let c = logger.finish().unwrap();
        assert_eq!(c.of(proto::Stream::PlannerStatus), 3);
        assert_eq!(c.dropped, 1);
        assert_eq!((c.refused, c.received.len()), (1 + 3 + 1, 1));
    }
}
