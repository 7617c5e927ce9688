//! The closed loop three ways: direct, the services in one process, and as processes of this
//! binary.

use super::*;

/// The closed loop three ways: one row of [`loop_cases`].
#[derive(Clone, Debug, Serialize)]
pub struct LoopRow {
    pub way: &'static str,
    pub sim_s: f64,
    /// The plant's loop, from its first tick to its last (start-up not counted), s.
    pub wall_s: f64,
    pub real_time_factor: f64,
    /// `wall_s` over the direct loop's.
    pub vs_direct: f64,
    pub missed_ticks: u64,
}

/// `seconds` of the 0.16 m climb (twice the wheel diameter; 0.3 m ahead) three ways, one after
/// the other, in lockstep: the cores called directly in one loop (the limit), the services over
/// zenoh in one process (four sessions on a loopback mesh), and each service its own process
/// (`hwlv service`, this binary, on loopback endpoints, with this configuration).
pub fn loop_cases(config: &Config, seconds: f64) -> Result<Vec<LoopRow>, CliError> {
    use hwlv_shells::clock::Clock;
    use hwlv_shells::direct::run_direct;
    use hwlv_shells::in_process::{run_in_process, InProcess, Interrupt};
    let height = 0.16;
    let terrain = hwlv_sim::Terrain::step_ahead(config, height, 0.3);
    let mut rows = Vec::new();
    let mut row = |way: &'static str, sim_s: f64, wall_s: f64, missed_ticks: u64| {
        let direct = rows.first().map_or(wall_s, |r: &LoopRow| r.wall_s);
        rows.push(LoopRow {
            way,
            sim_s,
            wall_s,
            real_time_factor: sim_s / wall_s.max(1e-9),
            vs_direct: wall_s / direct.max(1e-9),
            missed_ticks,
        });
    };
    eprintln!("bench: the loop [1/3] direct, {seconds} s of sim time");
    let d = run_direct(config, config, &terrain, seconds, 0.0)?.report;
    row("direct loop (no transport)", d.sim_time_s, d.wall_time_s, 0);
    eprintln!("bench: the loop [2/3] services over zenoh in one process");
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let lockstep = Clock::lockstep(std::time::Duration::from_millis(500));
    let (p, _) = rt.block_on(run_in_process(
        config,
        config,
        &terrain,
        InProcess::new(seconds, lockstep),
        None,
        &Interrupt::new(),
        &None,
    ))?;
    row(
        "four services, one process",
        p.sim_time_s,
        p.wall_time_s,
        p.missed_ticks,
    );
    eprintln!("bench: the loop [3/3] each service its own process");
    let j = services_as_processes(config, height, seconds)?;
    let num = |k: &str| j[k].as_f64().unwrap_or(f64::NAN);
    row(
        "four services, four processes",
        num("sim_time_s"),
        num("wall_time_s"),
        j["missed_ticks"].as_u64().unwrap_or(0),
    );
    Ok(rows)
}

/// Sensing, the planner and leg control as processes of this binary, then the plant, on
/// loopback endpoints (every pair linked); the plant's `--json` report. The others get SIGTERM
/// when the plant ends.
pub(super) fn services_as_processes(
    config: &Config,
    height: f64,
    seconds: f64,
) -> Result<serde_json::Value, CliError> {
    use std::process::{Command, Stdio};
    let exe = std::env::current_exe()?;
    let dir = std::env::temp_dir().join(format!("hwlv-bench-loop-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let config_file = dir.join("config.toml");
    std::fs::write(&config_file, config.to_toml_string())?;
    let mut ports = Vec::new();
    for _ in 0..4 {
        ports.push(format!(
            "tcp/127.0.0.1:{}",
            hwlv_shells::net::free_loopback_port()?
        ));
    }
    // plant 0, sensing 1, planner 2, leg control 3: each listens on its own and connects to
    // those before it.
    let command = |name: &str, i: usize| {
        let mut c = Command::new(&exe);
        c.arg("--config")
            .arg(&config_file)
            .args(["service", name, "--listen", &ports[i]])
            .env("HWLV_SUPERVISED", "1")
            .stdin(Stdio::null())
            .stderr(Stdio::null());
        for p in &ports[..i] {
            c.args(["--connect", p]);
        }
        c
    };
    // Stopped however this ends (SIGTERM, then SIGKILL after 5 s).
    let mut others = Children(Vec::new());
    for (name, i) in [("sensing", 1), ("planner", 2), ("leg_control", 3)] {
        others
            .0
            .push(command(name, i).stdout(Stdio::null()).spawn()?);
    }
    let plant = command("plant", 0)
        .args([
            "--json",
            "--step-height",
            &height.to_string(),
            "--seconds",
            &seconds.to_string(),
        ])
        .stdout(Stdio::piped())
        .output();
    drop(others);
    std::fs::remove_dir_all(&dir).ok();
    let plant = plant?;
    serde_json::from_slice(&plant.stdout)
        .map_err(|e| anyhow::anyhow!("the plant process's report ({}): {e}", plant.status).into())
}

/// Child processes stopped when dropped: SIGTERM, then SIGKILL for any still running 5 s later.
pub(super) struct Children(Vec<std::process::Child>);

impl Drop for Children {
    fn drop(&mut self) {
        for c in &self.0 {
            if let Some(pid) = i32::try_from(c.id())
                .ok()
                .and_then(rustix::process::Pid::from_raw)
            {
                let _ = rustix::process::kill_process(pid, rustix::process::Signal::TERM);
            }
        }
        let deadline = Instant::now() + std::time::Duration::from_secs(5);
        for c in &mut self.0 {
            while matches!(c.try_wait(), Ok(None)) && Instant::now() < deadline {
                std::thread::sleep(std::time::Duration::from_millis(20));
            }
            if matches!(c.try_wait(), Ok(None)) {
                let _ = c.kill();
                let _ = c.wait();
            }
        }
    }
}
