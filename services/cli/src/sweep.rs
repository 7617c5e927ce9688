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

/// One climb of a sweep or an envelope, judged on ground truth.
#[derive(Clone, Debug, PartialEq)]
pub struct SweepRow {
    pub height_m: f64,
    /// Every leg climbed, no fall, and a true margin of stability above 0 at every tick.
    pub success: bool,
    /// How the robot fell, if it did (a failure that is not a fall ended safe).
    pub fell: Option<String>,
    pub legs_climbed: u8,
    /// From the first step detection to the end, s of sim time (when it succeeded).
    pub climb_time_s: Option<f64>,
    pub sim_time_s: f64,
    /// Least true MoS on three loaded wheels, and on four, m.
    pub min_mos_m: Option<f64>,
    pub min_mos_four_m: Option<f64>,
    /// Largest support-load deviation from W/3 where the chassis stood at its planned centre
    /// of pressure, and on any tick on three wheels.
    pub max_load_imbalance: Option<f64>,
    pub max_load_deviation_three: Option<f64>,
    /// The planner's CoG estimate against the truth, m, and how far its MoS estimate exceeded
    /// the true one, m.
    pub max_cog_error_m: Option<f64>,
    pub max_mos_overestimate_m: Option<f64>,
    /// The least margin the planner estimated on three legs, m.
    pub min_estimated_mos_m: Option<f64>,
    pub max_tilt_deg: f64,
    /// Ticks on which a link other than a wheel touched the terrain.
    pub link_contact_ticks: u64,
    pub wall_time_s: f64,
    /// Why it did not succeed.
    pub reason: Option<String>,
}

impl SweepRow {
    pub fn from_report(height_m: f64, r: &RunReport, wall_time_s: f64) -> SweepRow {
        let reason = r.failure(height_m > 0.0);
        let detected = r.phases.iter().find(|p| p.phase == Phase::StepDetected);
        let done = r.phases.iter().rev().find(|p| p.phase == Phase::Done);
        let climb_time_s = match (reason.is_none(), detected, done) {
            (true, Some(a), Some(b)) => Some(b.t_s - a.t_s),
            _ => None,
        };
        let m = &r.metrics;
        SweepRow {
            height_m,
            success: reason.is_none(),
            fell: m.fall.map(|f| f.to_string()),
            legs_climbed: r.legs_climbed,
            climb_time_s,
            sim_time_s: r.sim_time_s,
            min_mos_m: m.min_mos_m,
            min_mos_four_m: m.min_mos_four_m,
            max_load_imbalance: m.max_load_imbalance,
            max_load_deviation_three: m.max_load_deviation_three,
            max_cog_error_m: m.max_cog_error_m,
            max_mos_overestimate_m: m.max_mos_overestimate_m,
            min_estimated_mos_m: m.min_estimated_mos_m,
            max_tilt_deg: m.max_tilt_deg,
            link_contact_ticks: m.non_wheel_contact_ticks,
            wall_time_s,
            reason,
        }
    }
}

impl SweepRow {
    /// The row as a JSON object, the fields named as in the struct.
    pub fn to_json(&self) -> serde_json::Map<String, serde_json::Value> {
        let v = serde_json::json!({
            "height_m": self.height_m,
            "success": self.success,
            "fell": self.fell,
            "legs_climbed": self.legs_climbed,
            "climb_time_s": self.climb_time_s,
            "sim_time_s": self.sim_time_s,
            "min_mos_m": self.min_mos_m,
            "min_mos_four_m": self.min_mos_four_m,
            "max_load_imbalance": self.max_load_imbalance,
            "max_load_deviation_three": self.max_load_deviation_three,
            "max_cog_error_m": self.max_cog_error_m,
            "max_mos_overestimate_m": self.max_mos_overestimate_m,
            "min_estimated_mos_m": self.min_estimated_mos_m,
            "max_tilt_deg": self.max_tilt_deg,
            "link_contact_ticks": self.link_contact_ticks,
            "wall_time_s": self.wall_time_s,
            "reason": self.reason,
        });
        match v {
            serde_json::Value::Object(m) => m,
            _ => serde_json::Map::new(),
        }
    }
}

/// One climb to make: the controllers' and the plant's configurations and the step.
#[derive(Clone, Debug)]
pub struct ClimbCase {
    pub config: Config,
    pub plant: Config,
    pub height_m: f64,
}

/// Climbs each case, `jobs` at a time, in the direct loop (the robot starting `distance_m`
/// before the face, at most `seconds` of sim time each, then 10 s on: what the robot holds
/// after the end must hold), calling `done(index, row, finished, total)` as each ends. Rows
/// in the order of `cases`.
pub fn run_cases(
    cases: &[ClimbCase],
    distance_m: f64,
    seconds: f64,
    jobs: usize,
    done: &(dyn Fn(usize, &SweepRow, usize, usize) + Sync),
) -> anyhow::Result<Vec<SweepRow>> {
    let next = AtomicUsize::new(0);
    let finished = AtomicUsize::new(0);
    // A climb that could not run (not one that failed: that is a row) ends the sweep: the
    // workers take no further case, and the error is returned once the running ones end.
    let stop = AtomicBool::new(false);
    let rows: Mutex<Vec<Option<anyhow::Result<SweepRow>>>> =
        Mutex::new((0..cases.len()).map(|_| None).collect());
    let worker = || loop {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        let i = next.fetch_add(1, Ordering::Relaxed);
        let Some(case) = cases.get(i) else { break };
        let terrain = Terrain::step_ahead(&case.plant, case.height_m, distance_m);
        let t0 = Instant::now();
        let row = run_direct(&case.config, &case.plant, &terrain, seconds, 10.0).map(|run| {
            SweepRow::from_report(case.height_m, &run.report, t0.elapsed().as_secs_f64())
        });
        match &row {
            Ok(r) => done(
                i,
                r,
                finished.fetch_add(1, Ordering::Relaxed) + 1,
                cases.len(),
            ),
            Err(_) => stop.store(true, Ordering::Relaxed),
        }
        if let Ok(mut rows) = rows.lock() {
            rows[i] = Some(row);
        }
    };
    std::thread::scope(|s| {
        for _ in 0..jobs.clamp(1, cases.len().max(1)) {
            s.spawn(worker);
        }
    });
    let rows = rows
        .into_inner()
        .map_err(|_| anyhow::anyhow!("a sweep worker panicked"))?;
    // Cases are taken in order, so those left untaken after an error all come after it: the
    // first error in order is the one returned.
    rows.into_iter()
        .zip(cases)
        .map(|(r, c)| {
            let h = c.height_m;
            r.unwrap_or_else(|| Err(anyhow::anyhow!("the {h} m climb did not run")))
                .map_err(|e| e.context(format!("the {h} m climb")))
        })
        .collect()
}

/// Climbs each height with the controllers on `config` and the plant on `plant`.
pub fn sweep(
    config: &Config,
    plant: &Config,
    heights: &[f64],
    distance_m: f64,
    seconds: f64,
    jobs: usize,
    done: &(dyn Fn(&SweepRow, usize, usize) + Sync),
) -> anyhow::Result<Vec<SweepRow>> {
    let cases: Vec<ClimbCase> = heights
        .iter()
        .map(|h| ClimbCase {
            config: config.clone(),
            plant: plant.clone(),
            height_m: *h,
        })
        .collect();
    run_cases(&cases, distance_m, seconds, jobs, &|_, r, n, t| {
        done(r, n, t)
    })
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
        let e = sweep(
            &config,
            &config,
            &[0.04, 0.08, 0.12],
            0.3,
            5.0,
            1,
            &|_, _, _| {
                calls.fetch_add(1, Ordering::Relaxed);
            },
        )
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
