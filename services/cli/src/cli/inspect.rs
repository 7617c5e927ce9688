//! `hwlv inspect FILE.rrd [--json] [--partial]`: what a recording holds, read back through the
//! Rerun SDK's decoder (not a side file): duration, entities and their rows, the phases with
//! their times, the least MoS, peak forces per leg, and what the logger received per stream.

use std::io::Write;
use std::path::PathBuf;

use clap::Args;

use super::{bad_input, CliError};

#[derive(Debug, Args)]
pub struct InspectArgs {
    /// The recording (.rrd).
    pub file: PathBuf,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Read a file that ends inside a message (cut short) up to its last whole message.
    #[arg(long)]
    pub partial: bool,
    /// Print every entity with its rows (the human report lists a summary).
    #[arg(long)]
    pub entities: bool,
}

pub fn run(args: &InspectArgs, out: &mut dyn Write) -> Result<(), CliError> {
    let i = hwlv_viewer::inspect(&args.file, args.partial).map_err(bad_input)?;
    if args.json {
        writeln!(out, "{}", serde_json::to_string(&i)?)?;
        return Ok(());
    }
    writeln!(
        out,
        "{}: {:.1} MB, Rerun {}, {}",
        i.path.display(),
        i.bytes as f64 / 1e6,
        i.rerun_version,
        if i.complete {
            "complete"
        } else {
            "not closed by its writer (no footer): read up to its last whole message"
        }
    )?;
    writeln!(
        out,
        "{:.3} s of sim time, ticks {} to {}; {} entities",
        i.duration_s,
        i.first_tick,
        i.last_tick,
        i.entities.len()
    )?;
    let shown: Vec<_> = i
        .entities
        .iter()
        .filter(|(path, _)| {
            args.entities
                || path.ends_with("/chassis")
                || path.contains("/mos")
                || path.starts_with("events")
        })
        .collect();
    for (path, rows) in shown {
        writeln!(
            out,
            "  {path}: {} rows ({} static)",
            rows.rows, rows.static_rows
        )?;
    }
    writeln!(out, "phases:")?;
    for p in &i.phases {
        writeln!(out, "  {:8.3} s  {}", p.t_s, p.text)?;
    }
    match i.min_mos_m {
        Some(m) => writeln!(out, "least MoS published by the planner: {m:.4} m")?,
        None => writeln!(out, "no MoS published")?,
    }
    for (leg, p) in &i.peak_forces {
        writeln!(
            out,
            "{leg}: F_x {:.1} to {:.1} N, F_z {:.1} to {:.1} N",
            p.fx_min_n, p.fx_max_n, p.fz_min_n, p.fz_max_n
        )?;
    }
    let streams: Vec<String> = i.received.iter().map(|(k, n)| format!("{k} {n}")).collect();
    writeln!(
        out,
        "the logger received: {}; refused or dropped {}",
        streams.join(", "),
        i.refused
    )?;
    Ok(())
}
