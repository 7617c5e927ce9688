//! What the process tests share: a child killed on drop, a free port, a router started, a
//! child's stderr collected, and the planner's status watched through a router as any client
//! could.
#![allow(dead_code, clippy::unwrap_used)]

use std::io::{BufRead, BufReader, Read};
use std::process::{Child, Command, Stdio};
use std::sync::{mpsc, Arc, Mutex};

use hwlv_protocol as proto;

/// Kills the child when dropped, so that a failing test leaves no process behind (a launch's
/// services stop with it).
pub struct Guard(pub Child);

impl Drop for Guard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `hwlv router ARGS`, once it says it is up (its stderr in the panic where it does not).
pub fn start_router<S: AsRef<std::ffi::OsStr>>(args: &[S]) -> Guard {
    let mut router = Guard(
        Command::new(env!("CARGO_BIN_EXE_hwlv"))
            .arg("router")
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let mut line = String::new();
    BufReader::new(router.0.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    if !line.contains(" up") {
        let mut err = String::new();
        router
            .0
            .stderr
            .take()
            .unwrap()
            .read_to_string(&mut err)
            .unwrap();
        panic!("the router did not come up: {line} {err}");
    }
    router
}

/// A loopback port free now, below Linux's ephemeral range (32768-60999). A port the OS hands
/// out for `bind(0)` lies inside that range, where any outgoing connection of the test's other
/// processes (a zenoh peer dialling out) may take it as its source port before the service meant
/// to listen on it has started: the service then fails to listen ("address in use"), as one CI
/// run's plant did. Tests of one binary run on threads: a counter spreads them. A port any
/// socket still holds is skipped too, one in TIME_WAIT included: the test's own bind (Rust sets
/// `SO_REUSEADDR`) passes there, but zenoh's listener does not (an earlier test's closed links
/// left it, and a process test failed with "address already in use" 1 of 14 runs).
pub fn free_port() -> u16 {
    use std::sync::atomic::{AtomicU32, Ordering};
    const LOW: u32 = 20000;
    const SPAN: u32 = 12000;
    static NEXT: AtomicU32 = AtomicU32::new(0);
    let start = std::process::id().wrapping_mul(7919);
    loop {
        let k = NEXT.fetch_add(1, Ordering::Relaxed);
        let port = (LOW + start.wrapping_add(k.wrapping_mul(37)) % SPAN) as u16;
        if !held_ports().contains(&port) && std::net::TcpListener::bind(("127.0.0.1", port)).is_ok()
        {
            return port;
        }
        assert!(k < 100_000, "no free loopback port in {LOW}-{}", LOW + SPAN);
    }
}

/// The local ports of every TCP socket of this machine's network namespace, in any state, from
/// `/proc/net/tcp` and `/proc/net/tcp6` (empty where they cannot be read).
fn held_ports() -> std::collections::BTreeSet<u16> {
    ["/proc/net/tcp", "/proc/net/tcp6"]
        .iter()
        .filter_map(|f| std::fs::read_to_string(f).ok())
        .flat_map(|table| {
            table
                .lines()
                .skip(1)
                .filter_map(|line| {
                    let local = line.split_whitespace().nth(1)?;
                    u16::from_str_radix(local.rsplit(':').next()?, 16).ok()
                })
                .collect::<Vec<_>>()
        })
        .collect()
}

/// The child's stderr lines as they come (collected by a thread).
pub fn stderr_lines(g: &mut Guard) -> Arc<Mutex<Vec<String>>> {
    let log: Arc<Mutex<Vec<String>>> = Arc::default();
    let l = log.clone();
    let stderr = g.0.stderr.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            l.lock().unwrap().push(line);
        }
    });
    log
}

/// The planner status of robot `hwlv1`, received by a zenoh client of the router at `endpoint`.
pub struct StatusWatch {
    pub rx: mpsc::Receiver<proto::PlannerStatus>,
    _session: (zenoh::Session, zenoh::pubsub::Subscriber<()>),
    _rt: tokio::runtime::Runtime,
}

pub fn watch_status(endpoint: &str) -> StatusWatch {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .unwrap();
    let robot = proto::RobotId::new("hwlv1").unwrap();
    let (tx, rx) = mpsc::channel();
    let session = rt.block_on(async {
        let c = hwlv_shells::net::session_config(
            hwlv_shells::net::Mode::Client,
            &[],
            &[endpoint.to_string()],
        )
        .unwrap();
        let s = zenoh::open(c).await.unwrap();
        let sub = s
            .declare_subscriber(proto::Stream::PlannerStatus.key(&robot))
            .callback(move |sample| {
                if let Ok(proto::Message::PlannerStatus(st)) =
                    proto::decode(&sample.payload().to_bytes())
                {
                    let _ = tx.send(st);
                }
            })
            .await
            .unwrap();
        (s, sub)
    });
    StatusWatch {
        rx,
        _session: session,
        _rt: rt,
    }
}
