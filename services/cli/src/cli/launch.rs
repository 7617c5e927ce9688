//! `hwlv launch FILE.toml`: starts the services one host runs, each as its own process
//! (`hwlv service NAME ...`, or `hwlv router`), and supervises them: a service that dies is
//! restarted after a backoff that doubles with each failure in a row (a restarted planner
//! resumes from its saved state). When this host's plant ends the run, the others are stopped
//! and the launch exits with the plant's status; without a plant it runs until SIGINT or
//! SIGTERM, which it passes on to every service.
//!
//! The launch file (TOML; relative paths are relative to the file's directory, but a relative
//! `state` is in the run directory, `--run-dir`, so that the files the services write stay out
//! of the directory the launch file is kept in):
//!
//! ```toml
//! robot = "hwlv1"                 # the robot id of every service (default: the config's)
//! config = "robot.toml"           # hwlv configuration (default: the embedded one)
//! faults = "faults.toml"          # a fault file for every service (optional)
//!
//! [zenoh]                         # the default session of every service (not the router's)
//! mode = "client"                 # "peer" (default) or "client"
//! connect = ["tcp/10.0.0.1:7447"]
//! listen = []
//! tls_dir = "/etc/hwlv/certs"     # mutual TLS (deploy/tls/make-certs.sh); endpoints tls/...
//! # config = "zenoh/client.json5" # a zenoh configuration file instead of the above
//!
//! [restart]
//! policy = "on-failure"           # "never", "on-failure" (default) or "always"
//! initial_backoff_s = 0.1
//! max_backoff_s = 5.0
//! max_restarts = 10               # per service; past it the launch stops everything, status 1
//!
//! [[service]]
//! name = "planner"                # router, plant, sensing, leg_control, planner, logger
//! state = "/var/lib/hwlv/planner.json"   # planner, leg control: where it saves its state
//! args = ["--json"]               # more arguments for this service
//! # connect, listen, mode, zenoh_config: this service's own session settings; a router takes
//! # only its own (it listens where the services connect, and connects to other routers only
//! # where its entry says so)
//! ```
//!
//! Each service's output lines reach the launch's stderr under its name (`planner | ...`); the
//! plant's stdout (its report) is the launch's stdout.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus};
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context};
use clap::Args;
use serde::Deserialize;

use super::{bad_input, Cli, CliError};

#[derive(Debug, Args)]
pub struct LaunchArgs {
    /// The launch file of this host (TOML).
    #[arg(value_name = "FILE")]
    pub file: PathBuf,
    /// A fault file for every service (replaces the launch file's `faults`).
    #[arg(long, value_name = "FILE")]
    pub faults: Option<PathBuf>,
    /// Where relative `state` files go, created if missing. Default: `hwlv-launch-<robot>` in
    /// the system's temporary directory.
    #[arg(long, value_name = "DIR")]
    pub run_dir: Option<PathBuf>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct ZenohSection {
    mode: Option<String>,
    #[serde(default)]
    connect: Vec<String>,
    #[serde(default)]
    listen: Vec<String>,
    config: Option<PathBuf>,
    tls_dir: Option<PathBuf>,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
enum Policy {
    Never,
    #[default]
    OnFailure,
    Always,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RestartSection {
    #[serde(default)]
    policy: Policy,
    #[serde(default = "default_initial_backoff")]
    initial_backoff_s: f64,
    #[serde(default = "default_max_backoff")]
    max_backoff_s: f64,
    #[serde(default = "default_max_restarts")]
    max_restarts: u32,
}

fn default_initial_backoff() -> f64 {
    0.1
}
fn default_max_backoff() -> f64 {
    5.0
}
fn default_max_restarts() -> u32 {
    10
}

impl Default for RestartSection {
    fn default() -> Self {
        RestartSection {
            policy: Policy::default(),
            initial_backoff_s: default_initial_backoff(),
            max_backoff_s: default_max_backoff(),
            max_restarts: default_max_restarts(),
        }
    }
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ServiceEntry {
    name: String,
    #[serde(default)]
    args: Vec<String>,
    mode: Option<String>,
    connect: Option<Vec<String>>,
    listen: Option<Vec<String>>,
    zenoh_config: Option<PathBuf>,
    state: Option<PathBuf>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct LaunchFile {
    robot: Option<String>,
    config: Option<PathBuf>,
    faults: Option<PathBuf>,
    #[serde(default)]
    zenoh: ZenohSection,
    #[serde(default)]
    restart: RestartSection,
    #[serde(default)]
    service: Vec<ServiceEntry>,
}

/// One service of the launch: how to start it, and how it is doing.
#[derive(Debug)]
struct Supervised {
    name: String,
    /// Arguments after the binary, for a first start and for a restart.
    first: Vec<String>,
    again: Vec<String>,
    child: Option<Child>,
    started: Instant,
    restarts: u32,
    /// Failures in a row (reset once it has run for `HEALTHY`).
    failures: u32,
    restart_at: Option<Instant>,
    done: bool,
}

/// A service that ran this long before it died starts its backoff afresh.
const HEALTHY: Duration = Duration::from_secs(10);
/// How long the services have to stop on SIGTERM before they are killed.
const STOP_GRACE: Duration = Duration::from_secs(5);

fn resolve(base: &Path, p: &Path) -> PathBuf {
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        base.join(p)
    }
}

fn display(p: &Path) -> String {
    p.display().to_string()
}

/// The arguments of each service of `file` (found in `base`; relative state files in
/// `run_dir`), first start and restart.
fn plan(
    cli: &Cli,
    file: &LaunchFile,
    base: &Path,
    run_dir: &Path,
    faults: Option<PathBuf>,
) -> Result<Vec<Supervised>, CliError> {
    if file.service.is_empty() {
        return Err(bad_input(anyhow!("no [[service]] to launch")));
    }
    let r = &file.restart;
    if !(r.initial_backoff_s.is_finite()
        && r.initial_backoff_s > 0.0
        && r.max_backoff_s >= r.initial_backoff_s)
    {
        return Err(bad_input(anyhow!(
            "restart: initial_backoff_s must be > 0 and max_backoff_s at least it, got {} and {}",
            r.initial_backoff_s,
            r.max_backoff_s
        )));
    }
    if let Some(id) = &file.robot {
        hwlv_protocol::RobotId::validate(id)
            .map_err(|e| bad_input(anyhow!("robot = {id:?}: {e}")))?;
    }
    let config = cli
        .config
        .clone()
        .or_else(|| file.config.as_ref().map(|c| resolve(base, c)));
    if let Some(c) = &config {
        hwlv_model::Config::from_file(c).map_err(bad_input)?;
    }
    let faults = faults.or_else(|| file.faults.as_ref().map(|f| resolve(base, f)));
    let mut seen = std::collections::BTreeSet::new();
    let mut out = Vec::new();
    for (i, s) in file.service.iter().enumerate() {
        let at = format!("service {} ({:?})", i + 1, s.name);
        let mut s = s.clone();
        if s.name != "router" {
            let service = super::common::service_arg(&s.name)
                .map_err(|e| bad_input(anyhow!("{at}: {e}, or router")))?;
            s.name = service.as_str().to_string();
        }
        let s = &s;
        if !seen.insert(s.name.clone()) {
            return Err(bad_input(anyhow!(
                "{at}: listed twice (one process per service per host)"
            )));
        }
        if s.state.is_some() && !["planner", "leg_control"].contains(&s.name.as_str()) {
            return Err(bad_input(anyhow!(
                "{at}: `state` is for the planner and leg control only"
            )));
        }
        let mut args: Vec<String> = Vec::new();
        if let Some(c) = &config {
            args.extend(["--config".into(), display(c)]);
        }
        let router = s.name == "router";
        if router {
            args.push("router".into());
        } else {
            args.extend(["service".into(), s.name.clone()]);
            if let Some(id) = &file.robot {
                args.extend(["--robot".into(), id.clone()]);
            }
        }
        let zc = s
            .zenoh_config
            .as_ref()
            .or(file.zenoh.config.as_ref())
            .map(|c| resolve(base, c));
        match zc.clone() {
            Some(c) => args.extend([
                if router { "-c" } else { "--zenoh-config" }.to_string(),
                display(&c),
            ]),
            None => {
                let mode = s.mode.as_ref().or(file.zenoh.mode.as_ref());
                if let Some(m) = mode.filter(|_| !router) {
                    if m != "peer" && m != "client" {
                        return Err(bad_input(anyhow!(
                            "{at}: zenoh mode {m:?}: \"peer\" or \"client\""
                        )));
                    }
                    args.extend(["--mode".into(), m.clone()]);
                }
                // The file's [zenoh] endpoints are the services' sessions: the router listens
                // where they connect, and is not told to connect to itself.
                let none = Vec::new();
                let (connect, listen) = if router {
                    (&none, &none)
                } else {
                    (&file.zenoh.connect, &file.zenoh.listen)
                };
                for e in s.connect.as_ref().unwrap_or(connect) {
                    args.extend(["--connect".into(), e.clone()]);
                }
                for e in s.listen.as_ref().unwrap_or(listen) {
                    args.extend(["--listen".into(), e.clone()]);
                }
            }
        }
        if let Some(d) = file.zenoh.tls_dir.as_ref().filter(|_| zc.is_none()) {
            args.extend(["--tls-dir".into(), display(&resolve(base, d))]);
        }
        if let Some(f) = faults.as_ref().filter(|_| !router) {
            args.extend(["--faults".into(), display(f)]);
        }
        if let Some(p) = &s.state {
            args.extend(["--state".into(), display(&resolve(run_dir, p))]);
        }
        args.extend(s.args.iter().cloned());
        let mut again = args.clone();
        if s.state.is_some() {
            again.push("--resume".into());
        }
        // A restarted logger writes the next segment of its recording beside what it wrote;
        // a recording from before this launch is refused here, before anything starts, so
        // that no restart continues it.
        if let Some((rrd, force)) = recording_of(&s.name, &args) {
            let segment = hwlv_viewer::segment_path(&rrd, 1);
            if let Some(old) = [&rrd, &segment].into_iter().find(|p| p.exists() && !force) {
                return Err(bad_input(anyhow!(
                    "{at}: the recording {} exists already and is left as it is (move it away, \
                     or put \"--force\" in the logger's args to replace it)",
                    old.display()
                )));
            }
            // The first start replaces what `--force` allows; a restart adds to its set.
            again.retain(|a| a != "--force");
            again.push("--segment".into());
        }
        out.push(Supervised {
            name: s.name.clone(),
            first: args,
            again,
            child: None,
            started: Instant::now(),
            restarts: 0,
            failures: 0,
            restart_at: None,
            done: false,
        });
    }
    Ok(out)
}

/// The recording a logger's `args` name with `--out`, and whether they `--force` it over.
fn recording_of(service: &str, args: &[String]) -> Option<(PathBuf, bool)> {
    if service != "logger" {
        return None;
    }
    let force = args.iter().any(|a| a == "--force");
    args.iter()
        .position(|a| a == "--out")
        .and_then(|i| args.get(i + 1))
        .map(|p| (PathBuf::from(p), force))
}

fn signal(child: &Child, sig: rustix::process::Signal) {
    if let Some(pid) = i32::try_from(child.id())
        .ok()
        .and_then(rustix::process::Pid::from_raw)
    {
        let _ = rustix::process::kill_process(pid, sig);
    }
}

fn describe(status: ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(c), _) => format!("exited with status {c}"),
        (None, Some(s)) => format!("was killed by signal {s}"),
        _ => "ended".to_string(),
    }
}

impl Supervised {
    fn spawn(&mut self, exe: &Path) -> anyhow::Result<()> {
        let args = if self.restarts == 0 {
            &self.first
        } else {
            &self.again
        };
        // The plant's report is the launch's output; everything else every service prints
        // goes to stderr, line by line under its name.
        let plant = self.name == "plant";
        let mut child = Command::new(exe)
            .args(args)
            // The service stops with its supervisor, however the supervisor ends.
            .env("HWLV_SUPERVISED", "1")
            .stdout(if plant {
                std::process::Stdio::inherit()
            } else {
                std::process::Stdio::piped()
            })
            .stderr(std::process::Stdio::piped())
            .spawn()
            .with_context(|| format!("starting {}", self.name))?;
        if let Some(stdout) = child.stdout.take() {
            prefix_lines(self.name.clone(), stdout);
        }
        if let Some(stderr) = child.stderr.take() {
            prefix_lines(self.name.clone(), stderr);
        }
        eprintln!(
            "launch: {} started (pid {}){}",
            self.name,
            child.id(),
            if self.restarts > 0 {
                format!(", restart {}", self.restarts)
            } else {
                String::new()
            }
        );
        self.child = Some(child);
        self.started = Instant::now();
        Ok(())
    }
}

/// Copies each line `from` prints to stderr as `name | line` (a thread, until it closes).
fn prefix_lines(name: String, from: impl std::io::Read + Send + 'static) {
    std::thread::spawn(move || {
        use std::io::BufRead;
        for line in std::io::BufReader::new(from).lines().map_while(Result::ok) {
            eprintln!("{name} | {line}");
        }
    });
}

/// Sets `flag` on SIGINT or SIGTERM (a thread with its own small runtime).
fn on_term(flag: std::sync::Arc<std::sync::atomic::AtomicBool>) -> anyhow::Result<()> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the signal watcher")?;
    let mut term = rt.block_on(async {
        tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
    })?;
    std::thread::spawn(move || {
        rt.block_on(async {
            tokio::select! {
                _ = tokio::signal::ctrl_c() => {}
                _ = term.recv() => {}
            }
        });
        flag.store(true, std::sync::atomic::Ordering::Relaxed);
    });
    Ok(())
}

/// Stops every running service: SIGTERM, then SIGKILL after [`STOP_GRACE`].
fn stop_all(services: &mut [Supervised]) {
    for s in services.iter() {
        if let Some(c) = &s.child {
            signal(c, rustix::process::Signal::TERM);
        }
    }
    let deadline = Instant::now() + STOP_GRACE;
    for s in services.iter_mut() {
        let Some(mut c) = s.child.take() else {
            continue;
        };
        loop {
            match c.try_wait() {
                Ok(Some(_)) | Err(_) => break,
                Ok(None) if Instant::now() >= deadline => {
                    eprintln!("launch: {} did not stop on SIGTERM; killing it", s.name);
                    let _ = c.kill();
                    let _ = c.wait();
                    break;
                }
                Ok(None) => std::thread::sleep(Duration::from_millis(20)),
            }
        }
    }
}

pub fn run(cli: &Cli, args: &LaunchArgs, _out: &mut dyn Write) -> Result<(), CliError> {
    let text = std::fs::read_to_string(&args.file)
        .with_context(|| format!("reading the launch file {}", args.file.display()))
        .map_err(bad_input)?;
    let file: LaunchFile = toml::from_str(&text)
        .map_err(|e| bad_input(anyhow!("launch file {}: {e}", args.file.display())))?;
    let base = args
        .file
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
        .to_path_buf();
    let run_dir = args.run_dir.clone().unwrap_or_else(|| {
        let robot = file.robot.as_deref().unwrap_or("hwlv");
        std::env::temp_dir().join(format!("hwlv-launch-{robot}"))
    });
    let mut services = plan(cli, &file, &base, &run_dir, args.faults.clone())?;
    if file.service.iter().any(|s| s.state.is_some()) {
        std::fs::create_dir_all(&run_dir)
            .with_context(|| format!("creating the run directory {}", run_dir.display()))
            .map_err(bad_input)?;
        eprintln!("launch: state files in {}", run_dir.display());
    }
    let restart = file.restart;
    let exe = std::env::current_exe().context("finding the hwlv binary")?;
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    on_term(stop.clone())?;
    for s in &mut services {
        if let Err(e) = s.spawn(&exe) {
            stop_all(&mut services);
            return Err(e.into());
        }
    }
    loop {
        if stop.load(std::sync::atomic::Ordering::Relaxed) {
            eprintln!("launch: stopping every service");
            stop_all(&mut services);
            return Ok(());
        }
        let now = Instant::now();
        for i in 0..services.len() {
            let s = &mut services[i];
            if s.restart_at.is_some_and(|at| at <= now) {
                s.restart_at = None;
                if let Err(e) = s.spawn(&exe) {
                    eprintln!("launch: {e:#}");
                    s.restart_at = Some(now + Duration::from_secs_f64(restart.max_backoff_s));
                }
                continue;
            }
            let Some(child) = s.child.as_mut() else {
                continue;
            };
            let Ok(Some(status)) = child.try_wait() else {
                continue;
            };
            s.child = None;
            if s.name == "plant" {
                // The plant owns the run: when it ends, the run has.
                eprintln!(
                    "launch: the plant {}; stopping the others",
                    describe(status)
                );
                stop_all(&mut services);
                return match status.code() {
                    Some(0) => Ok(()),
                    _ => Err(CliError {
                        error: anyhow!("the plant {}", describe(status)),
                        status: 1,
                    }),
                };
            }
            let again = match restart.policy {
                Policy::Never => false,
                Policy::OnFailure => !status.success(),
                Policy::Always => true,
            };
            if !again {
                eprintln!("launch: {} {}; not restarted", s.name, describe(status));
                s.done = true;
                continue;
            }
            if s.started.elapsed() >= HEALTHY {
                s.failures = 0;
            }
            s.failures += 1;
            s.restarts += 1;
            if s.restarts > restart.max_restarts {
                let why = format!(
                    "{} {} and was restarted {} times already (restart.max_restarts)",
                    s.name,
                    describe(status),
                    restart.max_restarts
                );
                eprintln!("launch: {why}; stopping every service");
                stop_all(&mut services);
                return Err(anyhow!(why).into());
            }
            let backoff = (restart.initial_backoff_s * 2f64.powi(s.failures as i32 - 1))
                .min(restart.max_backoff_s);
            eprintln!(
                "launch: {} {}; restarting in {backoff:.2} s",
                s.name,
                describe(status)
            );
            s.restart_at = Some(now + Duration::from_secs_f64(backoff));
        }
        if services.iter().all(|s| s.done) {
            eprintln!("launch: every service has ended");
            return Ok(());
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use clap::Parser;

    fn planned(text: &str) -> Vec<Supervised> {
        let cli = Cli::parse_from(["hwlv", "launch", "x.toml"]);
        let file: LaunchFile = toml::from_str(text).unwrap();
        plan(
            &cli,
            &file,
            Path::new("deploy"),
            Path::new("/run/hwlv"),
            None,
        )
        .unwrap()
    }

    #[test]
    fn the_router_is_not_told_to_connect_to_itself_and_state_goes_to_the_run_directory() {
        let services = planned(
            r#"
[zenoh]
mode = "client"
connect = ["tcp/127.0.0.1:7447"]

[[service]]
name = "router"
listen = ["tcp/127.0.0.1:7447"]

[[service]]
name = "planner"
state = "planner.json"

[[service]]
name = "leg_control"
state = "/var/lib/hwlv/leg_control.json"
"#,
        );
        let router = &services[0].first;
        assert_eq!(
            router.join(" "),
            "router --listen tcp/127.0.0.1:7447",
            "{router:?}"
        );
        let planner = services[1].first.join(" ");
        assert!(
            planner.contains("--connect tcp/127.0.0.1:7447"),
            "{planner}"
        );
        assert!(
            planner.contains("--state /run/hwlv/planner.json"),
            "{planner}"
        );
        assert!(services[1].again.join(" ").ends_with("--resume"));
        let leg_control = services[2].first.join(" ");
        assert!(
            leg_control.contains("--state /var/lib/hwlv/leg_control.json"),
            "{leg_control}"
        );
    }

    #[test]
    fn a_restarted_logger_adds_a_segment_and_never_forces_it_over() {
        let out = std::env::temp_dir().join(format!("hwlv-launch-plan-{}.rrd", std::process::id()));
        let text = format!(
            "[[service]]\nname = \"logger\"\nargs = [\"--out\", \"{}\", \"--force\"]\n",
            out.display()
        );
        let logger = &planned(&text)[0];
        assert!(
            logger.first.join(" ").ends_with("--force"),
            "{:?}",
            logger.first
        );
        let again = logger.again.join(" ");
        assert!(
            again.ends_with("--segment") && !again.contains("--force"),
            "{again}"
        );
        // Without --force, a recording that exists is refused before anything starts.
        std::fs::write(&out, "an earlier run").unwrap();
        let cli = Cli::parse_from(["hwlv", "launch", "x.toml"]);
        let file: LaunchFile = toml::from_str(&text.replace(", \"--force\"", "")).unwrap();
        let err = plan(&cli, &file, Path::new("."), Path::new("/run/hwlv"), None)
            .err()
            .unwrap();
        assert_eq!(err.status, 2);
        let why = err.error.to_string();
        assert!(why.contains("exists already"), "{why}");
        std::fs::remove_file(&out).unwrap();
    }
}
