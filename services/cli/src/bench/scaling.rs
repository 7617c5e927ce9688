//! N robots on one zenoh network, in lockstep and in realtime.

use super::*;

/// N robots on one zenoh network: one row of [`scaling_cases`].
#[derive(Clone, Debug, Serialize)]
pub struct ScalingRow {
    pub robots: usize,
    pub clock: &'static str,
    /// Sim time each robot ran, s.
    pub sim_s: f64,
    /// The longest of the robots' runs, from a plant's first tick to its last (the start-up,
    /// when sessions match and the plant waits for a recorder, is not counted), s.
    pub wall_s: f64,
    /// `wall_s` over the sim time of all robots together.
    pub wall_per_robot_sim_s: f64,
    /// `wall_s` over N × one robot's (the first row's): at most 1.1 is linear or better.
    pub vs_linear: f64,
    /// The least real-time factor (sim time over wall time) of any robot.
    pub least_real_time_factor: f64,
    /// The largest share of a robot's ticks without fresh targets.
    pub worst_missed_share: f64,
    /// Every robot climbed or drove as its phase should: no failure.
    pub all_ok: bool,
}

/// Robots `hwlv1` … `hwlvN`, each `seconds` of sim time toward a 0.12 m step, every service a
/// client of one router (an in-process zenoh session in router mode on loopback), all at once.
pub(super) async fn robots_on_one_network(
    config: &Config,
    n: usize,
    seconds: f64,
    clock: hwlv_shells::clock::Clock,
) -> anyhow::Result<Vec<hwlv_shells::report::RunReport>> {
    use hwlv_shells::in_process::{run_robot, Interrupt, PlantWorld, RobotSessions};
    use hwlv_shells::net::{free_loopback_port, session_config, Mode};
    let ep = format!("tcp/127.0.0.1:{}", free_loopback_port()?);
    let router = zenoh::open(session_config(
        Mode::Router,
        std::slice::from_ref(&ep),
        &[],
    )?)
    .await
    .map_err(|e| anyhow::anyhow!("opening the router: {e}"))?;
    let open = || async {
        zenoh::open(session_config(
            Mode::Client,
            &[],
            std::slice::from_ref(&ep),
        )?)
        .await
        .map_err(|e| anyhow::anyhow!("opening a client session: {e}"))
    };
    let mut runs = Vec::with_capacity(n);
    for k in 1..=n {
        let mut c = config.clone();
        c.robot.id = format!("hwlv{k}");
        let sessions = RobotSessions {
            plant: open().await?,
            sensing: open().await?,
            planner: open().await?,
            control: open().await?,
            logger: None,
        };
        runs.push((c, sessions));
    }
    // One robot that cannot run stops the others: the figures of the rest would not be the
    // figures of N robots.
    let stop = Interrupt::new();
    let handles: Vec<_> = runs
        .into_iter()
        .map(|(c, sessions)| {
            let stop = stop.clone();
            tokio::spawn(async move {
                let terrain = hwlv_sim::Terrain::step_ahead(&c, 0.12, 0.3);
                let run = run_robot(
                    sessions,
                    &c,
                    PlantWorld {
                        config: &c,
                        terrain: &terrain,
                    },
                    &hwlv_shells::in_process::InProcess::new(seconds, clock),
                    &stop,
                    &None,
                )
                .await;
                if run.is_err() {
                    stop.trigger();
                }
                run.map_err(|e| e.context(format!("robot {}", c.robot.id)))
            })
        })
        .collect();
    let mut reports = Vec::with_capacity(n);
    let mut first_error = None;
    for h in handles {
        match h.await {
            Ok(Ok((report, ..))) => reports.push(report),
            Ok(Err(e)) => {
                first_error.get_or_insert(e);
            }
            Err(e) => {
                stop.trigger();
                first_error.get_or_insert(anyhow::anyhow!("a robot's task failed: {e}"));
            }
        }
    }
    router
        .close()
        .await
        .map_err(|e| anyhow::anyhow!("closing the router: {e}"))?;
    match first_error {
        Some(e) => Err(e),
        None => Ok(reports),
    }
}

/// 1, 2, 4, 8 … robots on one zenoh network (`counts`), `lockstep_s` of sim time each in
/// lockstep, then `realtime_s` each in realtime, printing a progress line per run on stderr.
pub fn scaling_cases(
    config: &Config,
    counts: &[usize],
    lockstep_s: f64,
    realtime_s: f64,
) -> Result<Vec<ScalingRow>, CliError> {
    use hwlv_shells::clock::Clock;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let mut rows = Vec::new();
    for (clock, name, seconds) in [
        (
            Clock::lockstep(std::time::Duration::from_millis(500)),
            "lockstep",
            lockstep_s,
        ),
        (Clock::Realtime, "realtime", realtime_s),
    ] {
        if seconds <= 0.0 {
            continue;
        }
        let mut one = None;
        for (i, &n) in counts.iter().enumerate() {
            eprintln!(
                "bench: scaling [{}/{}] {n} robots, {name}, {seconds} s of sim time each",
                i + 1,
                counts.len()
            );
            let reports = rt.block_on(robots_on_one_network(config, n, seconds, clock))?;
            let wall = reports.iter().map(|r| r.wall_time_s).fold(0.0, f64::max);
            let one_wall = *one.get_or_insert(wall / n as f64);
            let sim: f64 = reports.iter().map(|r| r.sim_time_s).sum();
            rows.push(ScalingRow {
                robots: n,
                clock: name,
                sim_s: seconds,
                wall_s: wall,
                wall_per_robot_sim_s: wall / sim.max(1e-9),
                vs_linear: wall / (n as f64 * one_wall),
                least_real_time_factor: reports
                    .iter()
                    .map(|r| r.sim_time_s / r.wall_time_s.max(1e-9))
                    .fold(f64::INFINITY, f64::min),
                worst_missed_share: reports
                    .iter()
                    .map(|r| r.missed_ticks as f64 / r.ticks.max(1) as f64)
                    .fold(0.0, f64::max),
                all_ok: reports
                    .iter()
                    .all(|r| r.final_phase != hwlv_protocol::Phase::Failed),
            });
        }
    }
    Ok(rows)
}

/// The scaling target on the lockstep rows (N robots ≤ 1.1 × N × one robot) and how many
/// robots the realtime rows held: every plant at wall-clock pace (least real-time factor ≥
/// 0.99) with at most 5% of its ticks without fresh targets.
pub fn scaling_verdict(rows: &[ScalingRow]) -> String {
    let lockstep: Vec<&ScalingRow> = rows.iter().filter(|r| r.clock == "lockstep").collect();
    let worst = lockstep.iter().map(|r| r.vs_linear).fold(0.0, f64::max);
    let held = rows
        .iter()
        .filter(|r| r.clock == "realtime")
        .take_while(|r| {
            r.all_ok && r.least_real_time_factor >= 0.99 && r.worst_missed_share <= 0.05
        })
        .map(|r| r.robots)
        .last();
    let mut out = Vec::new();
    if !lockstep.is_empty() {
        out.push(format!(
            "lockstep: N robots take at most {worst:.2} × N × one robot's wall time (target ≤ 1.1: {})",
            if worst <= 1.1 { "met" } else { "NOT met" }
        ));
    }
    if rows.iter().any(|r| r.clock == "realtime") {
        out.push(match held {
            Some(n) => format!(
                "realtime: this machine holds {n} robot(s) at pace with at most 5% of ticks without fresh targets"
            ),
            None => "realtime: not even one robot held pace with at most 5% of ticks without fresh targets".into(),
        });
    }
    out.join("; ")
}
