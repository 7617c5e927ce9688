//! Protocol messages → Rerun archetypes, written to a recording (.rrd) and/or streamed live.
//!
//! The per-tick streams (chassis pose, sensed forces, chassis height and pitch; the link poses,
//! force arrows and joint angles with the 3D scene, every `scene_every_ticks`) are gathered into
//! columns and sent as one chunk per entity every `batch_ticks` plant ticks:
//! a `log` call per value would cost more than the whole control loop. The planner's status
//! (MoS, CoP, support polygon, phases) is rarer and is logged as it comes.
//!
//! Two timelines: `tick` (the plant tick, `sim_time / dt`) and `sim_time` (seconds).

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use rerun::{RecordingStream, TimeColumn};

use hwlv_protocol::{self as proto, LegId, Link};

use crate::file_sink::{CheckedFile, Failure};
use crate::layout::{Layout, FORCE_PLOT_AXES};
use crate::scene::{RobotScene, TerrainBox, WheelVisual, CAPSULE_LINKS};

/// The application id of every hwlv recording.
pub const APP_ID: &str = "hwlv";
/// The plant tick timeline.
pub const TICK_TIMELINE: &str = "tick";
/// The sim time timeline (a duration in seconds).
pub const SIM_TIME_TIMELINE: &str = "sim_time";
/// Where the logger writes what it received per stream (one scalar entity per stream).
pub const RECEIVED_PREFIX: &str = "logger/received";
/// Where the logger writes the payloads it refused (not a frame of this protocol, another
/// robot, stale or duplicate).
pub const REFUSED_ENTITY: &str = "logger/refused";
/// The default address of a running viewer (`rerun` listens there).
pub const DEFAULT_VIEWER_URL: &str = "rerun+http://127.0.0.1:9876/proxy";

/// Where a recording goes.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Sink {
    /// An .rrd file, claimed as the mode says.
    File(PathBuf, FileMode),
    /// A running viewer (a `rerun+http://…/proxy` URL).
    Viewer(String),
}

/// How a recording claims its file: a recording is never written over unless asked to.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum FileMode {
    /// A new file; one that exists already is refused and left as it is.
    #[default]
    New,
    /// Replace the file if it exists.
    Replace,
    /// The next segment of the recording set that starts at the path (a logger restarted in the
    /// same run): the path itself while it does not exist, else the first free `stem.N.rrd`
    /// after the last segment, under the first segment's recording id.
    NextSegment,
}

/// Why a recording could not be started or written.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("cannot write the recording `{path}`: {reason}")]
    File { path: PathBuf, reason: String },
    #[error(
        "the recording `{path}` exists already and is left as it is (--force replaces it; or \
         write to another file)"
    )]
    Exists { path: PathBuf },
    #[error("cannot continue the recording set of `{path}`: {reason}")]
    Segment { path: PathBuf, reason: String },
    #[error("cannot stream to the viewer at `{url}`: {reason}")]
    Viewer { url: String, reason: String },
    #[error("a recording needs at least one sink (a file or a viewer)")]
    NoSink,
    #[error("rerun: {0}")]
    Rerun(String),
}

/// The file a recording writes for `path` in `mode`, opened, and the recording id it continues
/// (a later segment's). A new file is created here, so that two writers cannot both claim it.
fn claim(path: &Path, mode: FileMode) -> Result<(PathBuf, File, Option<String>), RecordError> {
    let open = |p: &Path, new: bool| {
        let mut o = std::fs::OpenOptions::new();
        o.write(true);
        if new {
            o.create_new(true);
        } else {
            o.create(true).truncate(true);
        }
        o.open(p).map_err(|e| match e.kind() {
            std::io::ErrorKind::AlreadyExists => RecordError::Exists { path: p.into() },
            _ => RecordError::File {
                path: p.into(),
                reason: e.to_string(),
            },
        })
    };
    match mode {
        FileMode::Replace => Ok((path.into(), open(path, false)?, None)),
        FileMode::New => {
            // A segment left beside it would join this recording's set.
            let segment = crate::segments::segment_path(path, 1);
            if segment.exists() && !path.exists() {
                return Err(RecordError::Exists { path: segment });
            }
            Ok((path.into(), open(path, true)?, None))
        }
        FileMode::NextSegment => {
            let set = crate::segments::segment_paths(path);
            let Some(first) = set.first() else {
                return Ok((path.into(), open(path, true)?, None));
            };
            let id = crate::inspect::recording_id(first).map_err(|e| RecordError::Segment {
                path: path.into(),
                reason: e.to_string(),
            })?;
            let next = crate::segments::segment_path(path, set.len());
            let file = open(&next, true)?;
            Ok((next, file, Some(id)))
        }
    }
}

pub(crate) fn rerun_err(e: impl std::fmt::Display) -> RecordError {
    RecordError::Rerun(e.to_string())
}

/// What the recorder needs besides the messages.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RecorderOptions {
    /// The plant's time step, ns (to number the ticks).
    pub tick_ns: u64,
    /// Link poses every this many ticks.
    pub scene_every_ticks: u32,
    /// Ticks per chunk.
    pub batch_ticks: u32,
    /// Force arrow length, m per N.
    pub force_arrow_m_per_n: f64,
}

/// The two time columns of a batch.
#[derive(Default)]
struct Times {
    ticks: Vec<i64>,
    secs: Vec<f64>,
}

impl Times {
    fn push(&mut self, at: Stamp) {
        self.ticks.push(at.tick);
        self.secs.push(at.secs);
    }

    /// Sends one chunk: these times beside the component columns, then starts over.
    fn send(
        &mut self,
        rec: &RecordingStream,
        path: &str,
        columns: rerun::SerializationResult<
            impl IntoIterator<Item = rerun::SerializedComponentColumn>,
        >,
    ) -> Result<(), RecordError> {
        let times = [
            TimeColumn::new_sequence(TICK_TIMELINE, self.ticks.drain(..)),
            TimeColumn::new_duration_secs(SIM_TIME_TIMELINE, self.secs.drain(..)),
        ];
        rec.send_columns(path, times, columns.map_err(rerun_err)?)
            .map_err(rerun_err)
    }
}

#[derive(Clone, Copy, Debug)]
struct Stamp {
    tick: i64,
    secs: f64,
}

#[derive(Default)]
struct ScalarColumn {
    times: Times,
    values: Vec<f64>,
}

impl ScalarColumn {
    fn push(&mut self, at: Stamp, v: f64) {
        self.times.push(at);
        self.values.push(v);
    }

    fn send(&mut self, rec: &RecordingStream, path: &str) -> Result<(), RecordError> {
        if self.values.is_empty() {
            return Ok(());
        }
        let columns = rerun::Scalars::new(self.values.drain(..)).columns_of_unit_batches();
        self.times.send(rec, path, columns)
    }
}

#[derive(Default)]
struct PoseColumn {
    times: Times,
    translations: Vec<[f32; 3]>,
    rotations: Vec<rerun::Quaternion>,
}

impl PoseColumn {
    fn push(&mut self, at: Stamp, pose: &Isometry3<f64>) {
        self.times.push(at);
        let t = pose.translation.vector.cast::<f32>();
        self.translations.push([t.x, t.y, t.z]);
        let q = pose.rotation.coords.cast::<f32>();
        self.rotations
            .push(rerun::Quaternion::from_xyzw([q.x, q.y, q.z, q.w]));
    }

    fn send(&mut self, rec: &RecordingStream, path: &str) -> Result<(), RecordError> {
        if self.translations.is_empty() {
            return Ok(());
        }
        let columns = rerun::Transform3D::update_fields()
            .with_many_translation(self.translations.drain(..))
            .with_many_quaternion(self.rotations.drain(..))
            .columns_of_unit_batches();
        self.times.send(rec, path, columns)
    }
}

/// Zero or one arrow per row.
#[derive(Default)]
struct ArrowColumn {
    times: Times,
    origins: Vec<[f32; 3]>,
    vectors: Vec<[f32; 3]>,
    lengths: Vec<usize>,
}

impl ArrowColumn {
    fn push(&mut self, at: Stamp, arrow: Option<([f64; 3], [f64; 3])>) {
        self.times.push(at);
        match arrow {
            Some((o, v)) => {
                self.origins.push(o.map(|x| x as f32));
                self.vectors.push(v.map(|x| x as f32));
                self.lengths.push(1);
            }
            None => self.lengths.push(0),
        }
    }

    fn send(&mut self, rec: &RecordingStream, path: &str) -> Result<(), RecordError> {
        if self.lengths.is_empty() {
            return Ok(());
        }
        let columns = rerun::Arrows3D::update_fields()
            .with_vectors(self.vectors.drain(..))
            .with_origins(self.origins.drain(..))
            .columns(self.lengths.drain(..).collect::<Vec<_>>());
        self.times.send(rec, path, columns)
    }
}

/// Everything gathered between two chunks.
#[derive(Default)]
struct Columns {
    chassis: PoseColumn,
    links: [[PoseColumn; 5]; 4],
    true_force: [ArrowColumn; 4],
    sensed_force: [ArrowColumn; 4],
    force_plots: [[ScalarColumn; 2]; 4],
    joint_plots: [[ScalarColumn; 3]; 4],
    height: ScalarColumn,
    pitch: ScalarColumn,
}

/// The last ground truth, for drawing what the controllers report in their own frames.
#[derive(Clone, Copy, Debug)]
struct Placement {
    /// Chassis position and yaw: the controllers' {W} frame is levelled but turns with the
    /// chassis, and its origin is the chassis origin.
    chassis_xy: [f64; 2],
    yaw: f64,
    /// Where the wheels are.
    wheels: [[f64; 3]; 4],
    /// Height of the ground the stability geometry is drawn on (mean wheel contact height).
    ground_z: f64,
    centre_of_mass: [f64; 3],
}

impl Placement {
    fn to_world(self, p: [f64; 2], z: f64) -> [f32; 3] {
        let (s, c) = self.yaw.sin_cos();
        [
            (self.chassis_xy[0] + c * p[0] - s * p[1]) as f32,
            (self.chassis_xy[1] + s * p[0] + c * p[1]) as f32,
            z as f32,
        ]
    }

    fn rotate(self, v: [f64; 3]) -> [f64; 3] {
        let (s, c) = self.yaw.sin_cos();
        [c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]]
    }
}

fn isometry(p: &proto::Pose) -> Isometry3<f64> {
    let [x, y, z, w] = p.orientation_xyzw;
    Isometry3::from_parts(
        Translation3::from(Vector3::from(p.position_m)),
        UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
    )
}

/// The rotation that turns +z onto `v` (rerun's capsules and cylinders run along local +z).
fn z_onto(v: &Vector3<f64>) -> rerun::Quaternion {
    let q = UnitQuaternion::rotation_between(&Vector3::z(), v).unwrap_or_else(|| {
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
    });
    let c = q.coords.cast::<f32>();
    rerun::Quaternion::from_xyzw([c.x, c.y, c.z, c.w])
}

fn rgb([r, g, b]: [u8; 3]) -> rerun::Color {
    rerun::Color::from_rgb(r, g, b)
}

const SENSED_COLOUR: [u8; 3] = [255, 140, 0];
const TRUE_COLOUR: [u8; 3] = [40, 120, 255];
const LINK_COLOUR: [u8; 3] = [150, 150, 160];
const WHEEL_COLOUR: [u8; 3] = [40, 40, 40];
const CHASSIS_COLOUR: [u8; 3] = [90, 110, 140];
const TERRAIN_COLOUR: [u8; 3] = [170, 160, 140];

/// Writes one robot's messages into a Rerun recording.
pub struct Recorder {
    rec: RecordingStream,
    /// The files written, as claimed (a segment's own path), each with its first write error.
    files: Vec<(PathBuf, Failure)>,
    layout: Layout,
    opts: RecorderOptions,
    columns: Columns,
    ticks_in_batch: u32,
    placement: Option<Placement>,
    last_phase: Option<(proto::Phase, Option<LegId>)>,
}

impl Recorder {
    /// Opens the sinks (a file is created at once, so a bad path is an error here, not later)
    /// and sends the blueprint.
    pub fn new(
        sinks: &[Sink],
        layout: Layout,
        opts: RecorderOptions,
    ) -> Result<Recorder, RecordError> {
        let mut out: Vec<Box<dyn rerun::sink::LogSink>> = Vec::new();
        let mut files = Vec::new();
        let mut recording_id = None;
        for s in sinks {
            match s {
                Sink::File(path, mode) => {
                    let (path, file, id) = claim(path, *mode)?;
                    recording_id = recording_id.or(id);
                    let (sink, failure) = CheckedFile::new(&path, file)?;
                    out.push(Box::new(sink));
                    files.push((path, failure));
                }
                Sink::Viewer(url) => {
                    let uri: rerun::external::re_uri::ProxyUri =
                        url.parse().map_err(|e| RecordError::Viewer {
                            url: url.clone(),
                            reason: format!(
                                "not a viewer address ({e}); expected e.g. {DEFAULT_VIEWER_URL}"
                            ),
                        })?;
                    out.push(Box::new(rerun::sink::GrpcSink::new(uri)));
                }
            }
        }
        if out.is_empty() {
            return Err(RecordError::NoSink);
        }
        let mut builder = rerun::RecordingStreamBuilder::new(APP_ID).default_enabled(true);
        if let Some(id) = recording_id {
            builder = builder.recording_id(id);
        }
        let rec = builder.set_sinks(out).map_err(rerun_err)?;
        let recorder = Recorder {
            rec,
            files,
            layout,
            opts,
            columns: Columns::default(),
            ticks_in_batch: 0,
            placement: None,
            last_phase: None,
        };
        recorder.send_blueprint()?;
        Ok(recorder)
    }

    /// The files this recording writes: for [`FileMode::NextSegment`], the segment's own path.
    pub fn files(&self) -> Vec<PathBuf> {
        self.files.iter().map(|(p, _)| p.clone()).collect()
    }

    /// The first write error of a file, with its path and the OS's reason.
    fn check_files(&self) -> Result<(), RecordError> {
        for (path, failure) in &self.files {
            if let Some(reason) = failure.lock().unwrap_or_else(|e| e.into_inner()).clone() {
                return Err(RecordError::File {
                    path: path.clone(),
                    reason,
                });
            }
        }
        Ok(())
    }

    /// The blueprint: the 3D scene and a view riding with the robot, beside the force and MoS
    /// plots and the phase log.
    fn send_blueprint(&self) -> Result<(), RecordError> {
        use rerun::blueprint::{
            Blueprint, BlueprintActivation, Horizontal, Spatial3DView, TextLogView, TimeSeriesView,
            Vertical,
        };
        let l = &self.layout;
        let plots = |axis: &str| {
            LegId::ALL
                .iter()
                .map(|leg| format!("+ {}", l.force_plot(*leg, axis)))
                .collect::<Vec<_>>()
        };
        let robot_root = l
            .chassis()
            .rsplit_once('/')
            .map_or_else(|| l.chassis(), |(root, _)| root.to_string());
        let blueprint = Blueprint::new(
            Horizontal::new([
                Vertical::new([
                    Spatial3DView::new("scene").with_origin("world").into(),
                    // In the chassis frame: the camera rides with the robot, framing its legs,
                    // the force arrows, the CoP and the support polygon (the terrain is left
                    // out, or the view would frame all of it).
                    Spatial3DView::new("robot (chassis frame)")
                        .with_origin(l.chassis())
                        .with_contents([format!("+ {robot_root}/**")])
                        .into(),
                ])
                .into(),
                Vertical::new([
                    TimeSeriesView::new("F_x per leg (Fig. 10)")
                        .with_contents(plots("fx"))
                        .into(),
                    TimeSeriesView::new("F_z per leg (Fig. 11)")
                        .with_contents(plots("fz"))
                        .into(),
                    TimeSeriesView::new("margin of stability")
                        .with_contents([format!("+ {}", l.mos_plot())])
                        .into(),
                    TextLogView::new("phases and events")
                        .with_origin(l.events())
                        .into(),
                ])
                .into(),
            ])
            .with_column_shares([3.0, 2.0]),
        );
        blueprint
            .send(
                &self.rec,
                BlueprintActivation {
                    make_active: true,
                    make_default: true,
                },
            )
            .map_err(rerun_err)
    }

    /// Logs the static scene: the world's axes, the terrain, the shapes of the robot's bodies
    /// and the names of the plotted series.
    pub fn log_scene(&self, scene: &RobotScene, terrain: &[TerrainBox]) -> Result<(), RecordError> {
        let rec = &self.rec;
        let l = &self.layout;
        let e = rerun_err;
        rec.log_static("world", &rerun::ViewCoordinates::RIGHT_HAND_Z_UP())
            .map_err(e)?;
        rec.log_static(
            Layout::terrain(),
            &rerun::Boxes3D::from_centers_and_half_sizes(
                terrain.iter().map(|b| b.centre_m.map(|x| x as f32)),
                terrain.iter().map(|b| b.half_size_m.map(|x| x as f32)),
            )
            .with_colors([rgb(TERRAIN_COLOUR)])
            .with_fill_mode(rerun::FillMode::Solid),
        )
        .map_err(e)?;
        rec.log_static(
            l.chassis(),
            &rerun::Boxes3D::from_half_sizes([scene.chassis_half_m.map(|x| x as f32)])
                .with_colors([rgb(CHASSIS_COLOUR)])
                .with_fill_mode(rerun::FillMode::Solid),
        )
        .map_err(e)?;
        let r = scene.link_radius_m as f32;
        for leg in LegId::ALL {
            for (k, link) in CAPSULE_LINKS.into_iter().enumerate() {
                let v = Vector3::from(scene.link_segments_m[leg.index()][k]);
                rec.log_static(
                    l.link(leg, link),
                    &rerun::Capsules3D::from_lengths_and_radii([v.norm() as f32], [r])
                        .with_quaternions([z_onto(&v)])
                        .with_colors([rgb(LINK_COLOUR)]),
                )
                .map_err(e)?;
            }
            let wheel = l.link(leg, Link::Wheel);
            match scene.wheel {
                WheelVisual::Cylinder { radius_m, width_m } => rec.log_static(
                    wheel,
                    &rerun::Cylinders3D::from_lengths_and_radii(
                        [width_m as f32],
                        [radius_m as f32],
                    )
                    // The axle is the wheel frame's y: turn +z onto +y.
                    .with_quaternions([z_onto(&Vector3::y())])
                    .with_colors([rgb(WHEEL_COLOUR)])
                    .with_fill_mode(rerun::FillMode::Solid),
                ),
                WheelVisual::Ball { radius_m } => rec.log_static(
                    wheel,
                    &rerun::Ellipsoids3D::from_radii([radius_m as f32])
                        .with_colors([rgb(WHEEL_COLOUR)])
                        .with_fill_mode(rerun::FillMode::Solid),
                ),
            }
            .map_err(e)?;
            for (axis, name) in FORCE_PLOT_AXES.iter().zip(["F_x", "F_z"]) {
                rec.log_static(
                    l.force_plot(leg, axis),
                    &rerun::SeriesLines::new().with_names([format!("{leg} {name} (N)")]),
                )
                .map_err(e)?;
            }
            for j in 1..=3 {
                rec.log_static(
                    l.joint_plot(leg, j),
                    &rerun::SeriesLines::new().with_names([format!("{leg} θ{j} (rad)")]),
                )
                .map_err(e)?;
            }
            rec.log_static(
                l.sensed_force(leg),
                &rerun::Arrows3D::update_fields().with_colors([rgb(SENSED_COLOUR)]),
            )
            .map_err(e)?;
            rec.log_static(
                l.true_force(leg),
                &rerun::Arrows3D::update_fields().with_colors([rgb(TRUE_COLOUR)]),
            )
            .map_err(e)?;
        }
        for (path, name) in [
            (l.mos_plot(), "MoS (m)"),
            (l.height_plot(), "chassis height (m)"),
            (l.pitch_plot(), "chassis pitch (rad)"),
        ] {
            rec.log_static(path, &rerun::SeriesLines::new().with_names([name]))
                .map_err(e)?;
        }
        Ok(())
    }

    fn stamp(&self, h: &proto::Header) -> Stamp {
        self.stamp_at(h.sim_time_ns)
    }

    /// The plant tick nearest `sim_time_ns`, and the time in seconds.
    fn stamp_at(&self, sim_time_ns: u64) -> Stamp {
        let tick_ns = self.opts.tick_ns.max(1);
        Stamp {
            tick: ((sim_time_ns + tick_ns / 2) / tick_ns) as i64,
            secs: sim_time_ns as f64 * 1e-9,
        }
    }

    /// Sets the time of the next `log` calls (the stream's time is per thread).
    fn set_time(&self, at: Stamp) {
        self.rec.set_time_sequence(TICK_TIMELINE, at.tick);
        self.rec.set_duration_secs(SIM_TIME_TIMELINE, at.secs);
    }

    /// The 3D scene (link poses, force arrows) is drawn on every `scene_every_ticks`-th tick.
    fn is_scene_tick(&self, at: Stamp) -> bool {
        at.tick
            .rem_euclid(i64::from(self.opts.scene_every_ticks.max(1)))
            == 0
    }

    fn scaled(&self, f: [f64; 3]) -> [f64; 3] {
        f.map(|x| x * self.opts.force_arrow_m_per_n)
    }

    /// One tick of ground truth: poses, true contact forces, chassis height and pitch.
    pub fn truth(&mut self, t: &proto::GroundTruth) {
        let at = self.stamp(&t.header);
        let chassis = isometry(&t.chassis);
        let scene_tick = self.is_scene_tick(at);
        let c = &mut self.columns;
        c.chassis.push(at, &chassis);
        if scene_tick {
            let inverse = chassis.inverse();
            for leg in LegId::ALL {
                for link in Link::ALL {
                    let pose = inverse * isometry(&t.legs[leg.index()].links[link.index()]);
                    c.links[leg.index()][link.index()].push(at, &pose);
                }
            }
        }
        let (_roll, pitch, yaw) = chassis.rotation.euler_angles();
        c.height.push(at, t.chassis.position_m[2]);
        c.pitch.push(at, pitch);
        let scale = self.opts.force_arrow_m_per_n;
        let mut contact_z = Vec::with_capacity(4);
        for leg in LegId::ALL {
            let contact = t.legs[leg.index()].contact.as_ref();
            if let Some(k) = contact {
                contact_z.push(k.point_m[2]);
            }
            if scene_tick {
                c.true_force[leg.index()].push(
                    at,
                    contact.map(|k| (k.point_m, k.force_n.map(|x| x * scale))),
                );
            }
        }
        let wheels =
            LegId::ALL.map(|leg| t.legs[leg.index()].links[Link::Wheel.index()].position_m);
        let ground_z = if contact_z.is_empty() {
            self.placement.map_or(0.0, |p| p.ground_z)
        } else {
            contact_z.iter().sum::<f64>() / contact_z.len() as f64
        };
        self.placement = Some(Placement {
            chassis_xy: [t.chassis.position_m[0], t.chassis.position_m[1]],
            yaw,
            wheels,
            ground_z,
            centre_of_mass: t.centre_of_mass_m,
        });
        self.ticks_in_batch += 1;
    }

    /// `batch_ticks` ticks of truth are gathered: time to [`flush`](Self::flush).
    pub fn batch_full(&self) -> bool {
        self.ticks_in_batch >= self.opts.batch_ticks
    }

    /// Joint angles from the encoders, with the scene (they are what the link poses show).
    pub fn readings(&mut self, r: &proto::SensorReadings) {
        let at = self.stamp(&r.header);
        if !self.is_scene_tick(at) {
            return;
        }
        for leg in LegId::ALL {
            for j in 0..3 {
                self.columns.joint_plots[leg.index()][j]
                    .push(at, r.legs[leg.index()].joint_angles_rad[j]);
            }
        }
    }

    /// Sensed forces: F_x and F_z in {W} per leg (eq. 6) every tick, and the sensed arrow at
    /// each wheel with the scene.
    pub fn sensing(&mut self, s: &proto::SensingState) {
        let at = self.stamp(&s.header);
        let scene_tick = self.is_scene_tick(at);
        for leg in LegId::ALL {
            let f = s.legs[leg.index()].force_world_n;
            self.columns.force_plots[leg.index()][0].push(at, f[0]);
            self.columns.force_plots[leg.index()][1].push(at, f[2]);
            if !scene_tick {
                continue;
            }
            let arrow = self
                .placement
                .map(|p| (p.wheels[leg.index()], self.scaled(p.rotate(f))));
            self.columns.sensed_force[leg.index()].push(at, arrow);
        }
    }

    /// The planner's status: MoS, measured and target CoP, the whole robot's CoG on the ground,
    /// the support polygon, and a line in the phase log on every phase change or event.
    pub fn status(&mut self, s: &proto::PlannerStatus) -> Result<(), RecordError> {
        let at = self.stamp(&s.header);
        self.set_time(at);
        let rec = &self.rec;
        let l = &self.layout;
        let e = rerun_err;
        if let Some(m) = s.mos_m {
            rec.log(l.mos_plot(), &rerun::Scalars::single(m))
                .map_err(e)?;
        }
        if let Some(p) = self.placement {
            let z = p.ground_z;
            for (path, cop, colour) in [
                (
                    l.measured_cop(),
                    s.measured_cop_m,
                    rerun::Color::from_rgb(220, 30, 30),
                ),
                (
                    l.target_cop(),
                    s.target_cop_m,
                    rerun::Color::from_rgb(30, 180, 60),
                ),
            ] {
                match cop {
                    Some(c) => rec.log(
                        path,
                        &rerun::Points3D::new([p.to_world(c, z)])
                            .with_radii([0.01])
                            .with_colors([colour]),
                    ),
                    None => rec.log(path, &rerun::Points3D::clear_fields()),
                }
                .map_err(e)?;
            }
            let g = p.centre_of_mass;
            rec.log(
                l.cog_ground(),
                &rerun::Points3D::new([[g[0] as f32, g[1] as f32, z as f32]])
                    .with_radii([0.008])
                    .with_colors([rerun::Color::from_rgb(20, 20, 20)]),
            )
            .map_err(e)?;
            let mut strip: Vec<[f32; 3]> = s
                .support_polygon_m
                .iter()
                .map(|v| p.to_world(*v, z))
                .collect();
            if let Some(first) = strip.first().copied() {
                strip.push(first);
            }
            rec.log(
                l.support_polygon(),
                &rerun::LineStrips3D::new([strip])
                    .with_colors([rerun::Color::from_rgb(230, 200, 0)]),
            )
            .map_err(e)?;
        }
        let phase = (s.phase, s.lifted_leg);
        let changed = self.last_phase != Some(phase);
        if changed || s.event.is_some() {
            let leg = s
                .lifted_leg
                .map_or_else(|| "all".to_string(), |l| l.to_string());
            // A phase change carries its own event, which starts with the phase's name.
            let text = match &s.event {
                Some(ev) => format!("{leg}: {ev}"),
                None => format!("{leg}: {}", s.phase),
            };
            rec.log(
                l.events(),
                &rerun::TextLog::new(text).with_level(if s.event.is_some() {
                    rerun::TextLogLevel::INFO
                } else {
                    rerun::TextLogLevel::DEBUG
                }),
            )
            .map_err(e)?;
        }
        self.last_phase = Some(phase);
        Ok(())
    }

    /// What the logger received per stream and refused, as of `header`'s time (cumulative).
    pub fn counts(
        &mut self,
        sim_time_ns: u64,
        received: &BTreeMap<String, u64>,
        refused: u64,
    ) -> Result<(), RecordError> {
        self.set_time(self.stamp_at(sim_time_ns));
        for (stream, n) in received {
            self.rec
                .log(
                    format!("{RECEIVED_PREFIX}/{stream}"),
                    &rerun::Scalars::single(*n as f64),
                )
                .map_err(rerun_err)?;
        }
        self.rec
            .log(REFUSED_ENTITY, &rerun::Scalars::single(refused as f64))
            .map_err(rerun_err)
    }

    /// Sends every gathered column as one chunk per entity. It does not wait: the file sink's
    /// own thread encodes and writes each chunk as it comes.
    pub fn flush(&mut self) -> Result<(), RecordError> {
        let rec = &self.rec;
        let l = &self.layout;
        let c = &mut self.columns;
        c.chassis.send(rec, &l.chassis())?;
        for leg in LegId::ALL {
            let i = leg.index();
            for link in Link::ALL {
                c.links[i][link.index()].send(rec, &l.link(leg, link))?;
            }
            c.true_force[i].send(rec, &l.true_force(leg))?;
            c.sensed_force[i].send(rec, &l.sensed_force(leg))?;
            for (k, axis) in FORCE_PLOT_AXES.iter().enumerate() {
                c.force_plots[i][k].send(rec, &l.force_plot(leg, axis))?;
            }
            for j in 0..3 {
                c.joint_plots[i][j].send(rec, &l.joint_plot(leg, j + 1))?;
            }
        }
        c.height.send(rec, &l.height_plot())?;
        c.pitch.send(rec, &l.pitch_plot())?;
        self.ticks_in_batch = 0;
        // A write that failed since the last flush is an error now, not at the end.
        self.check_files()
    }

    /// Sends what is gathered, waits until the sinks have written everything, and closes the
    /// recording: a file gets its footer and is complete.
    pub fn finish(mut self) -> Result<(), RecordError> {
        self.flush()?;
        let flushed = self.rec.flush_blocking();
        self.check_files()?;
        flushed.map_err(rerun_err)?;
        // Disconnecting drops the sinks: each file writes its footer then.
        self.rec.disconnect();
        self.check_files()
    }
}
