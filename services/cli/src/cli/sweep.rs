//! `hwlv sweep --heights FROM:TO:STEP`: the step-height sweep; `hwlv sweep --envelope FILE`: the
//! robustness envelope. A table (or JSON) and a Rerun recording of it.

use std::io::{IsTerminal, Write};
use std::path::PathBuf;

use clap::Args;
use serde_json::json;

use super::{bad_input, load_config, Cli, CliError};
use crate::sweep::{highest_climbed, parse_heights, sweep, SweepRow};

#[derive(Debug, Args)]
pub struct SweepArgs {
    /// The step heights, m: FROM:TO:STEP, both ends included (e.g. 0.04:0.20:0.02). With
    /// `--envelope`, they replace its height axis.
    #[arg(
        long,
        value_name = "FROM:TO:STEP",
        required_unless_present = "envelope"
    )]
    pub heights: Option<String>,
    /// An envelope file: axes of configuration keys (the controllers' and the plant's) and
    /// the step height; their product, or a seeded sample of it, is climbed.
    #[arg(long, value_name = "FILE")]
    pub envelope: Option<PathBuf>,
    /// Climb a seeded sample of this many of the envelope's cases (instead of its `sample`).
    #[arg(long, value_name = "N", requires = "envelope")]
    pub sample: Option<usize>,
    /// The seed of the sample (instead of the envelope's `seed`).
    #[arg(long, value_name = "N", requires = "envelope")]
    pub seed: Option<u64>,
    /// The plant's physics where they differ from the controllers' model (as for `hwlv climb`).
    #[arg(long, value_name = "FILE")]
    pub plant_config: Option<PathBuf>,
    /// Distance of the step's face ahead of the front wheels at the start, m (default: the
    /// envelope's, else 0.3).
    #[arg(long, value_name = "M", allow_negative_numbers = true)]
    pub step_distance: Option<f64>,
    /// Sim time each climb may take at most, s (default: the envelope's, else 300).
    #[arg(long, allow_negative_numbers = true)]
    pub seconds: Option<f64>,
    /// Climbs run at a time. Default: the machine's cores.
    #[arg(long, value_name = "N")]
    pub jobs: Option<usize>,
    /// The recording of the table and its plots against the step height (Rerun .rrd).
    #[arg(long, value_name = "FILE", default_value = "sweep.rrd")]
    pub out: PathBuf,
    /// Write no recording.
    #[arg(long)]
    pub no_file: bool,
    /// Replace the `--out` file if it exists (an existing recording is otherwise refused, before
    /// any climb, and kept as it is).
    #[arg(long, conflicts_with = "no_file")]
    pub force: bool,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// A row's outcome in a table: climbed, failed safe, or fell.
pub(super) fn outcome(r: &SweepRow) -> &'static str {
    match (r.success, r.fell.is_some()) {
        (true, _) => "yes",
        (false, true) => "FELL",
        (false, false) => "no (safe)",
    }
}

/// The table of a sweep, in Markdown (printed, and the recording's document).
fn table(rows: &[SweepRow], wheel_diameter_m: f64) -> String {
    let opt = |x: Option<f64>, f: &dyn Fn(f64) -> String| x.map_or("-".to_string(), f);
    let mut t = String::from(
        "| step height | × wheel diameter | climbed | legs | climb time | least MoS | largest load deviation | link contact ticks | wall time | why not |\n\
         | ---: | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |\n",
    );
    for r in rows {
        t.push_str(&format!(
            "| {:.3} m | {:.2} | {} | {} | {} | {} | {} | {} | {:.1} s | {} |\n",
            r.height_m,
            r.height_m / wheel_diameter_m,
            outcome(r),
            r.legs_climbed,
            opt(r.climb_time_s, &|v| format!("{v:.1} s")),
            opt(r.min_mos_m, &|v| format!("{v:.3} m")),
            opt(r.max_load_imbalance, &|v| format!("{:.1}%", 100.0 * v)),
            r.link_contact_ticks,
            r.wall_time_s,
            r.reason.as_deref().unwrap_or("").replace('|', "/"),
        ));
    }
    t
}

fn summary(rows: &[SweepRow], wheel_diameter_m: f64) -> String {
    match highest_climbed(rows) {
        Some(h) => format!(
            "Highest step climbed: {h:.3} m, {:.2} × the wheel diameter ({wheel_diameter_m:.3} m).",
            h / wheel_diameter_m
        ),
        None => "No step climbed.".to_string(),
    }
}

/// What a sweep and an envelope check before any climb: the jobs and the recording's path.
pub(super) struct Checked<'a> {
    pub jobs: usize,
    pub recording: Option<&'a PathBuf>,
}

pub(super) fn check<'a>(args: &'a SweepArgs, cases: usize) -> Result<Checked<'a>, CliError> {
    if args.jobs == Some(0) {
        return Err(bad_input(anyhow::anyhow!("--jobs must be at least 1")));
    }
    let recording = (!args.no_file).then_some(&args.out);
    if let Some(path) = recording {
        // A bad path is an error now, not after the climbs.
        let dir = path.parent().filter(|d| !d.as_os_str().is_empty());
        if let Some(d) = dir.filter(|d| !d.is_dir()) {
            return Err(bad_input(anyhow::anyhow!(
                "--out {}: the directory {} does not exist",
                path.display(),
                d.display()
            )));
        }
        if path.exists() && !args.force {
            return Err(bad_input(hwlv_viewer::RecordError::Exists {
                path: path.clone(),
            }));
        }
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    Ok(Checked {
        jobs: args.jobs.unwrap_or(cores).min(cases.max(1)),
        recording,
    })
}

/// Progress on stderr: a bar redrawn in place on a terminal, a line per climb otherwise.
pub(super) fn progress(what: &str, r: &SweepRow, done: usize, total: usize) {
    let width = 30;
    let filled = width * done / total.max(1);
    let outcome = if r.success {
        "climbed".to_string()
    } else if r.fell.is_some() {
        format!("FELL ({} legs)", r.legs_climbed)
    } else {
        format!("not climbed ({} legs)", r.legs_climbed)
    };
    let bar = format!(
        "[{}{}] {done}/{total}  {what} {outcome}, {:.1} s wall",
        "=".repeat(filled),
        " ".repeat(width - filled),
        r.wall_time_s
    );
    if std::io::stderr().is_terminal() {
        eprint!("\r\x1b[2K{bar}");
        if done == total {
            eprintln!();
        }
    } else {
        eprintln!("{bar}");
    }
}

pub fn run(cli: &Cli, args: &SweepArgs, out: &mut dyn Write) -> Result<(), CliError> {
    let config = load_config(cli)?;
    let plant = match &args.plant_config {
        Some(p) => config.plant_overlay_file(p).map_err(bad_input)?,
        None => config.clone(),
    };
    if let Some(path) = &args.envelope {
        return super::envelope_cmd::run(args, path, &config, &plant, out);
    }
    let spec = args.heights.as_deref().unwrap_or_default();
    let heights = parse_heights(spec).map_err(|e| bad_input(anyhow::anyhow!(e)))?;
    let step_distance = args.step_distance.unwrap_or(0.3);
    let seconds = args.seconds.unwrap_or(300.0);
    super::common::check_run(step_distance, seconds)?;
    let Checked { jobs, recording } = check(args, heights.len())?;
    let wheel_diameter_m = 2.0 * hwlv_model::RobotModel::from_config(&config).wheel_radius_m;
    eprintln!(
        "sweep: {} heights from {:.3} m to {:.3} m, {jobs} at a time",
        heights.len(),
        heights[0],
        heights[heights.len() - 1]
    );
    let rows = sweep(
        &config,
        &plant,
        &heights,
        step_distance,
        seconds,
        jobs,
        &|r, done, total| progress(&format!("{:.3} m", r.height_m), r, done, total),
    )?;

    let md = table(&rows, wheel_diameter_m);
    if let Some(path) = recording {
        let points: Vec<hwlv_viewer::SweepPoint> = rows
            .iter()
            .map(|r| hwlv_viewer::SweepPoint {
                height_m: r.height_m,
                success: r.success,
                climb_time_s: r.climb_time_s,
                min_mos_m: r.min_mos_m,
                max_load_imbalance: r.max_load_imbalance,
            })
            .collect();
        let doc = format!("{md}\n{}\n", summary(&rows, wheel_diameter_m));
        hwlv_viewer::record_sweep(path, &points, &doc)?;
    }
    if args.json {
        let highest = highest_climbed(&rows);
        writeln!(
            out,
            "{}",
            json!({
                "wheel_diameter_m": wheel_diameter_m,
                "highest_climbed_m": highest,
                "highest_climbed_wheel_diameters": highest.map(|h| h / wheel_diameter_m),
                "recording": recording.map(|p| p.display().to_string()),
                "heights": rows.iter().map(|r| {
                    let mut j = r.to_json();
                    j.insert("wheel_diameters".into(), json!(r.height_m / wheel_diameter_m));
                    serde_json::Value::Object(j)
                }).collect::<Vec<_>>(),
            })
        )?;
    } else {
        write!(out, "{md}")?;
        writeln!(out, "{}", summary(&rows, wheel_diameter_m))?;
        if let Some(p) = recording {
            writeln!(
                out,
                "Recording: {} (open it with `rerun {}`)",
                p.display(),
                p.display()
            )?;
        }
    }
    Ok(())
}
