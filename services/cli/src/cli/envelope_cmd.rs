//! `hwlv sweep --envelope FILE`: the robustness envelope's cases climbed, a table of each with
//! the pass rate, the falls and the least true margins, JSON, and a Rerun recording with a
//! success/fall map per pair of axes and each figure against each axis.

use std::io::Write;
use std::path::Path;

use serde_json::json;

use hwlv_model::Config;
use hwlv_viewer::{EnvelopeAxis, EnvelopeCase, Outcome};

use super::sweep::{check, outcome, progress, Checked, SweepArgs};
use super::{bad_input, CliError};
use crate::envelope::Envelope;
use crate::sweep::{parse_heights, run_cases, SweepRow};

/// What an envelope's cases add up to.
#[derive(Debug)]
struct Summary {
    cases: usize,
    climbed: usize,
    fell: usize,
    least_mos_m: Option<f64>,
    least_mos_four_m: Option<f64>,
    max_cog_error_m: Option<f64>,
    max_mos_overestimate_m: Option<f64>,
}

fn fold(
    rows: &[SweepRow],
    f: impl Fn(&SweepRow) -> Option<f64>,
    pick: fn(f64, f64) -> f64,
) -> Option<f64> {
    rows.iter().filter_map(f).reduce(pick)
}

impl Summary {
    fn of(rows: &[SweepRow]) -> Summary {
        Summary {
            cases: rows.len(),
            climbed: rows.iter().filter(|r| r.success).count(),
            fell: rows.iter().filter(|r| r.fell.is_some()).count(),
            least_mos_m: fold(rows, |r| r.min_mos_m, f64::min),
            least_mos_four_m: fold(rows, |r| r.min_mos_four_m, f64::min),
            max_cog_error_m: fold(rows, |r| r.max_cog_error_m, f64::max),
            max_mos_overestimate_m: fold(rows, |r| r.max_mos_overestimate_m, f64::max),
        }
    }

    fn pass_rate(&self) -> f64 {
        self.climbed as f64 / self.cases.max(1) as f64
    }

    fn line(&self) -> String {
        let m = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{v:.3} m"));
        format!(
            "{} cases: {} climbed ({:.1}%), {} fell, {} failed safe. Least true MoS {} on three \
             wheels, {} on four; the planner's CoG estimate off by up to {}, its MoS estimate \
             above the truth by up to {}.",
            self.cases,
            self.climbed,
            100.0 * self.pass_rate(),
            self.fell,
            self.cases - self.climbed - self.fell,
            m(self.least_mos_m),
            m(self.least_mos_four_m),
            m(self.max_cog_error_m),
            m(self.max_mos_overestimate_m),
        )
    }
}

fn table(axes: &[&str], labels: &[Vec<String>], rows: &[SweepRow]) -> String {
    let opt = |x: Option<f64>, f: &dyn Fn(f64) -> String| x.map_or("-".to_string(), f);
    let mm = |v: f64| format!("{:.1}", 1e3 * v);
    let mut t = String::new();
    t.push_str(&format!(
        "| {} | climbed | legs | climb time s | least MoS 3 mm | least MoS 4 mm | load dev. | CoG err. mm | MoS over-est. mm | least est. MoS 3 mm | link ticks | why not |\n",
        axes.join(" | ")
    ));
    t.push_str(&format!("|{}", " --- |".repeat(axes.len())));
    t.push_str(" --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |\n");
    for (l, r) in labels.iter().zip(rows) {
        t.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            l.join(" | "),
            outcome(r),
            r.legs_climbed,
            opt(r.climb_time_s, &|v| format!("{v:.1}")),
            opt(r.min_mos_m, &mm),
            opt(r.min_mos_four_m, &mm),
            opt(r.max_load_imbalance, &|v| format!("{:.1}%", 100.0 * v)),
            opt(r.max_cog_error_m, &mm),
            opt(r.max_mos_overestimate_m, &mm),
            opt(r.min_estimated_mos_m, &mm),
            r.link_contact_ticks,
            r.reason.as_deref().unwrap_or("").replace('|', "/"),
        ));
    }
    t
}

pub fn run(
    args: &SweepArgs,
    path: &Path,
    config: &Config,
    plant: &Config,
    out: &mut dyn Write,
) -> Result<(), CliError> {
    let bad = |e: String| bad_input(anyhow::anyhow!(e));
    let mut envelope = Envelope::from_file(path).map_err(bad)?;
    if let Some(spec) = &args.heights {
        envelope = envelope.with_heights(&parse_heights(spec).map_err(bad)?);
    }
    if args.sample.is_some() {
        envelope.sample = args.sample;
    }
    if let Some(seed) = args.seed {
        envelope.seed = seed;
    }
    if envelope.sample == Some(0) {
        return Err(bad("--sample must be at least 1".into()));
    }
    let step_distance = args
        .step_distance
        .or(envelope.step_distance_m)
        .unwrap_or(0.3);
    let seconds = args.seconds.or(envelope.seconds).unwrap_or(300.0);
    super::common::check_run(step_distance, seconds)?;
    let levels = envelope.case_levels().map_err(bad)?;
    let default_height = config.terrain.steps.first().map_or(0.0, |s| s.height_m);
    // Every case is built (and any bad key refused) before the first climb.
    let cases = levels
        .iter()
        .map(|l| envelope.case(l, config, plant, default_height))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| bad(format!("envelope `{}`: {e}", path.display())))?;
    let Checked { jobs, recording } = check(args, cases.len())?;
    let labels: Vec<Vec<String>> = levels
        .iter()
        .map(|l| {
            envelope
                .axes
                .iter()
                .zip(l)
                .map(|(a, i)| a.levels[*i].label.clone())
                .collect()
        })
        .collect();
    eprintln!(
        "envelope {}: {} of {} cases, {jobs} at a time",
        path.display(),
        cases.len(),
        envelope.product_len()
    );
    let rows = run_cases(
        &cases,
        step_distance,
        seconds,
        jobs,
        &|i, r, done, total| progress(&labels[i].join(", "), r, done, total),
    )?;
    let names: Vec<&str> = envelope.axes.iter().map(|a| a.name.as_str()).collect();
    let md = table(&names, &labels, &rows);
    let summary = Summary::of(&rows);
    if let Some(p) = recording {
        let axes: Vec<EnvelopeAxis> = envelope
            .axes
            .iter()
            .map(|a| EnvelopeAxis {
                name: a.name.clone(),
                levels: a.levels.iter().map(|l| l.label.clone()).collect(),
            })
            .collect();
        let recorded: Vec<EnvelopeCase> = levels
            .iter()
            .zip(&rows)
            .map(|(l, r)| EnvelopeCase {
                levels: l.clone(),
                outcome: match (r.success, r.fell.is_some()) {
                    (true, _) => Outcome::Climbed,
                    (false, true) => Outcome::Fell,
                    (false, false) => Outcome::FailedSafe,
                },
                figures: vec![
                    ("min_mos_m", r.min_mos_m),
                    ("min_mos_four_m", r.min_mos_four_m),
                    ("max_load_imbalance", r.max_load_imbalance),
                    ("max_cog_error_m", r.max_cog_error_m),
                    ("max_mos_overestimate_m", r.max_mos_overestimate_m),
                    ("climb_time_s", r.climb_time_s),
                ],
            })
            .collect();
        hwlv_viewer::record_envelope(p, &axes, &recorded, &format!("{md}\n{}\n", summary.line()))?;
    }
    if args.json {
        let cases: Vec<_> = labels
            .iter()
            .zip(&rows)
            .map(|(l, r)| {
                let mut j = r.to_json();
                j.insert(
                    "levels".into(),
                    names
                        .iter()
                        .zip(l)
                        .map(|(n, v)| (n.to_string(), json!(v)))
                        .collect::<serde_json::Map<_, _>>()
                        .into(),
                );
                serde_json::Value::Object(j)
            })
            .collect();
        writeln!(
            out,
            "{}",
            json!({
                "envelope": path.display().to_string(),
                "cases": summary.cases,
                "product": envelope.product_len(),
                "climbed": summary.climbed,
                "fell": summary.fell,
                "pass_rate": summary.pass_rate(),
                "least_mos_m": summary.least_mos_m,
                "least_mos_four_m": summary.least_mos_four_m,
                "max_cog_error_m": summary.max_cog_error_m,
                "max_mos_overestimate_m": summary.max_mos_overestimate_m,
                "recording": recording.map(|p| p.display().to_string()),
                "results": cases,
            })
        )?;
    } else {
        write!(out, "{md}")?;
        writeln!(out, "{}", summary.line())?;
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
