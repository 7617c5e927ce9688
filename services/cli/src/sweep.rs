//! `hwlv sweep`: the step-height envelope. Each height is climbed by the cores in one direct loop
//! (the same cores and the same sequence as over zenoh in lockstep, without the transport), on
//! as many threads as the machine has cores, and judged on ground truth.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

use hwlv_model::Config;
use hwlv_protocol::Phase;
use hwlv_sim::Terrain;

use hwlv_shells::direct::run_direct;

use hwlv_shells::report::RunReport;

/// At most this many heights in one sweep.
pub const MAX_HEIGHTS: usize = 200;

/// The heights of `FROM:TO:STEP` (m), FROM and TO included.
pub fn parse_heights(spec: &str) -> Result<Vec<f64>, String> {
    let at = format!("--heights {spec:?}");
    let parts: Vec<&str> = spec.split(':').collect();
    let [from, to, step] = parts[..] else {
        return Err(format!(
            "{at}: expected FROM:TO:STEP in m, e.g. 0.04:0.20:0.02"
        ));
    };
    let num = |name: &str, x: &str| -> Result<f64, String> {
        match x.trim().parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => Err(format!("{at}: {name} {x:?} is not a number")),
        }
    };
    let (from, to, step) = (num("FROM", from)?, num("TO", to)?, num("STEP", step)?);
    if !(0.0..=1.0).contains(&from) || !(0.0..=1.0).contains(&to) {
        return Err(format!("{at}: heights must be in [0, 1] m"));
    }
    if to < from {
        return Err(format!("{at}: TO ({to}) is below FROM ({from})"));
    }
    if step <= 0.0 {
        return Err(format!("{at}: STEP must be above 0, got {step}"));
    }
    // Counted in whole steps, with a tolerance for decimal steps (0.04:0.2:0.04 has 5).
    let n = ((to - from) / step + 1e-9).floor() as usize + 1;
    if n > MAX_HEIGHTS {
        return Err(format!("{at}: {n} heights; at most {MAX_HEIGHTS}"));
    }
    Ok((0..n)
        .map(|k| ((from + k as f64 * step) * 1e6).round() / 1e6)
        .collect())
}

/// One height of a sweep, judged on ground truth.
#[derive(Clone, Debug, PartialEq)]
pub struct SweepRow {
    pub height_m: f64,
    pub success: bool,
    pub legs_climbed: u8,
    /// From the first step detection to the end, s of sim time (when it succeeded).
    pub climb_time_s: Option<f64>,
    pub sim_time_s: f64,
    pub min_mos_m: Option<f64>,
    pub max_load_imbalance: Option<f64>,
    /// Ticks on which a link other than a wheel touched the terrain.
    pub link_contact_ticks: u64,
    pub wall_time_s: f64,
    /// Why it did not succeed.
    pub reason: Option<String>,
}

impl SweepRow {
    fn from_report(height_m: f64, r: &RunReport, wall_time_s: f64) -> SweepRow {
        let reason = r.failure(height_m > 0.0);
        let detected = r.phases.iter().find(|p| p.phase == Phase::StepDetected);
        let done = r.phases.iter().rev().find(|p| p.phase == Phase::Done);
        let climb_time_s = match (reason.is_none(), detected, done) {
            (true, Some(a), Some(b)) => Some(b.t_s - a.t_s),
            _ => None,
        };
        SweepRow {
            height_m,
            success: reason.is_none(),
            legs_climbed: r.legs_climbed,
            climb_time_s,
            sim_time_s: r.sim_time_s,
            min_mos_m: r.metrics.min_mos_m,
            max_load_imbalance: r.metrics.max_load_imbalance,
            link_contact_ticks: r.metrics.non_wheel_contact_ticks,
            wall_time_s,
            reason,
        }
    }
}

/// Climbs each height, `jobs` at a time (the robot starting `distance_m` before the face, at
/// most `seconds` of sim time each), calling `done(row, finished, total)` as each ends. Rows in
/// the order of `heights`.
pub fn sweep(
    config: &Config,
    heights: &[f64],
    distance_m: f64,
    seconds: f64,
    jobs: usize,
    done: &(dyn Fn(&SweepRow, usize, usize) + Sync),
) -> anyhow::Result<Vec<SweepRow>> {
    let next = AtomicUsize::new(0);
    let finished = AtomicUsize::new(0);
    // A climb that could not run (not one that failed: that is a row) ends the sweep: the
    // workers take no further height, and the error is returned once the running ones end.
    let stop = AtomicBool::new(false);
    let rows: Mutex<Vec<Option<anyhow::Result<SweepRow>>>> =
        Mutex::new((0..heights.len()).map(|_| None).collect());
    let worker = || loop {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        let i = next.fetch_add(1, Ordering::Relaxed);
        let Some(&h) = heights.get(i) else { break };
        let terrain = Terrain::step_ahead(config, h, distance_m);
        let t0 = Instant::now();
        // 10 s on after the end: what the robot holds after it must hold.
        let row = run_direct(config, &terrain, seconds, 10.0)
            .map(|run| SweepRow::from_report(h, &run.report, t0.elapsed().as_secs_f64()));
        match &row {
            Ok(r) => done(
                r,
                finished.fetch_add(1, Ordering::Relaxed) + 1,
                heights.len(),
            ),
            Err(_) => stop.store(true, Ordering::Relaxed),
        }
        if let Ok(mut rows) = rows.lock() {
            rows[i] = Some(row);
        }
    };
    std::thread::scope(|s| {
        for _ in 0..jobs.clamp(1, heights.len().max(1)) {
            s.spawn(worker);
        }
    });
    let rows = rows
        .into_inner()
        .map_err(|_| anyhow::anyhow!("a sweep worker panicked"))?;
    // Heights are taken in order, so those left untaken after an error all come after it: the
    // first error in order is the one returned.
    rows.into_iter()
        .zip(heights)
        .map(|(r, h)| {
            r.unwrap_or_else(|| Err(anyhow::anyhow!("the {h} m climb did not run")))
                .map_err(|e| e.context(format!("the {h} m climb")))
        })
        .collect()
}

/// The highest step climbed (m), if any.
pub fn highest_climbed(rows: &[SweepRow]) -> Option<f64> {
    rows.iter()
        .filter(|r| r.success && r.height_m > 0.0)
        .map(|r| r.height_m)
        .fold(None, |m, h| Some(m.map_or(h, |m: f64| m.max(h))))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn a_climb_that_cannot_run_fails_the_sweep_naming_its_height() {
        let mut config = Config::default();
        config.robot.id = "not/one/chunk".into();
        let calls = AtomicUsize::new(0);
        let e = sweep(&config, &[0.04, 0.08, 0.12], 0.3, 5.0, 1, &|_, _, _| {
            calls.fetch_add(1, Ordering::Relaxed);
        })
        .unwrap_err();
        let e = format!("{e:#}");
        assert!(e.contains("the 0.04 m climb") && e.contains("robot"), "{e}");
        assert_eq!(calls.load(Ordering::Relaxed), 0, "no row was reported done");
    }

    #[test]
    fn heights_from_to_step_and_what_is_wrong_with_them() {
        assert_eq!(
            parse_heights("0.04:0.2:0.04").unwrap(),
            vec![0.04, 0.08, 0.12, 0.16, 0.2]
        );
        assert_eq!(parse_heights("0.1:0.1:0.01").unwrap(), vec![0.1]);
        for (spec, says) in [
            ("0.04:0.2", "FROM:TO:STEP"),
            ("a:0.2:0.04", "FROM \"a\""),
            ("0.2:0.04:0.04", "below FROM"),
            ("0.04:0.2:0", "STEP must be above 0"),
            ("0.04:0.2:-0.1", "STEP must be above 0"),
            ("0.04:2:0.1", "[0, 1] m"),
            ("0:1:0.001", "at most 200"),
            ("0:NaN:0.1", "TO \"NaN\""),
        ] {
            let e = parse_heights(spec).unwrap_err();
            assert!(e.contains(says) && e.contains("--heights"), "{spec}: {e}");
        }
    }
}
