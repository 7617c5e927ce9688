//! Zenoh sessions for the services: peer mode on explicit endpoints, multicast scouting off, so
//! nothing leaves the machine unless the endpoints say so.

use anyhow::{anyhow, Context};

/// Zenoh's runtimes as the services use them: the reactors of accepted (`acc`) and connected
/// (`net`) links handed over to the readers' runtime (`rx`), unless `ZENOH_RUNTIME` says
/// otherwise.
pub const ZENOH_RUNTIMES: &str = "(acc: (handover: rx), net: (handover: rx))";

/// Sets [`ZENOH_RUNTIMES`] as `ZENOH_RUNTIME` unless it is set (a user's own choice wins).
///
/// A link's socket is registered with the reactor of the runtime that accepted or connected it,
/// while its reader runs on `rx`: each message then woke a reactor thread, which woke a reader
/// thread. With the two handed over, the reader's own runtime polls the socket, one thread
/// wake-up less per message; the lockstep loop took 0.71-0.92× the time (BENCHMARKS.md,
/// "Settings these figures rest on"). The writers stay on `tx`: handed over too,
/// a writer waited behind a reader's callback and ticks were missed.
///
/// Zenoh reads the variable once, when it first starts a runtime, so this must run before any
/// session opens, and before the process starts threads (it changes the environment): first
/// thing in `main`.
pub fn set_zenoh_runtimes() {
    if std::env::var_os("ZENOH_RUNTIME").is_none() {
        std::env::set_var("ZENOH_RUNTIME", ZENOH_RUNTIMES);
    }
}

/// The role of a zenoh session.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Mode {
    /// Talks to the peers it connects to or learns of (gossip), directly.
    Peer,
    /// Talks only through the router it connects to.
    Client,
    /// Routes for its clients and peers (`hwlv router`).
    Router,
}

impl Mode {
    fn as_str(self) -> &'static str {
        match self {
            Mode::Peer => "peer",
            Mode::Client => "client",
            Mode::Router => "router",
        }
    }
}

/// A zenoh peer configuration listening on `listen` and connecting to `connect`
/// ([`session_config`]).
pub fn peer_config(listen: &[String], connect: &[String]) -> anyhow::Result<zenoh::Config> {
    session_config(Mode::Peer, listen, connect)
}

/// A zenoh configuration in `mode`, listening on `listen` and connecting to `connect`, multicast
/// scouting off, with zenoh's default (universal) unicast transport. The low-latency transport
/// is not used: 2 of about 8 starts never completed their links. A client does not listen.
pub fn session_config(
    mode: Mode,
    listen: &[String],
    connect: &[String],
) -> anyhow::Result<zenoh::Config> {
    let mut c = zenoh::Config::default();
    let json = |v: &[String]| serde_json::to_string(v).unwrap_or_else(|_| "[]".into());
    let set = |c: &mut zenoh::Config, key: &str, value: &str| {
        c.insert_json5(key, value)
            .map_err(|e| anyhow!("zenoh config `{key}` = {value}: {e}"))
    };
    set(&mut c, "mode", &format!("\"{}\"", mode.as_str()))?;
    if mode == Mode::Client {
        // A client started before its router waits for it (10 s), retrying every 50 ms at
        // first, rather than fail at once.
        set(&mut c, "connect/timeout_ms", "10000")?;
        set(
            &mut c,
            "connect/retry",
            r#"{"period_init_ms": 50, "period_max_ms": 1000, "period_increase_factor": 2}"#,
        )?;
    }
    // A `Drop` publisher (the telemetry) waits at most 100 µs for room in a full queue toward
    // one receiver before it drops the message for that receiver alone (zenoh's default, 1 ms,
    // costs the publisher that long per message while an observer is slow). The `data` and
    // `data_low` (log batches) queues hold 16 batches (zenoh's default, 4, fills in a moment of
    // CPU contention: an express message is a batch of its own).
    set(
        &mut c,
        "transport/link/tx/queue/congestion_control/drop/wait_before_drop",
        "100",
    )?;
    set(&mut c, "transport/link/tx/queue/size/data", "16")?;
    set(&mut c, "transport/link/tx/queue/size/data_low", "16")?;
    set(&mut c, "scouting/multicast/enabled", "false")?;
    set(&mut c, "listen/endpoints", &json(listen))?;
    set(&mut c, "connect/endpoints", &json(connect))?;
    Ok(c)
}

/// Mutual TLS for a session of identity `name`, with the certificates of
/// `deploy/tls/make-certs.sh` in `dir`: `ca.pem`, `NAME.pem`, `NAME-key.pem`. The certificate is
/// presented both ways (a router listens with it, a client or peer connects with it), so the
/// router's access control knows the session by its common name. Endpoints are then `tls/...`.
pub fn with_tls(c: &mut zenoh::Config, dir: &std::path::Path, name: &str) -> anyhow::Result<()> {
    let file = |f: String| -> anyhow::Result<String> {
        let p = dir.join(&f);
        if !p.is_file() {
            return Err(anyhow!(
                "TLS: no {} (make the certificates with deploy/tls/make-certs.sh {} {name})",
                p.display(),
                dir.display()
            ));
        }
        Ok(serde_json::to_string(&p.display().to_string()).unwrap_or_default())
    };
    let ca = file("ca.pem".into())?;
    let cert = file(format!("{name}.pem"))?;
    let key = file(format!("{name}-key.pem"))?;
    for (k, v) in [
        ("root_ca_certificate", &ca),
        ("listen_certificate", &cert),
        ("listen_private_key", &key),
        ("connect_certificate", &cert),
        ("connect_private_key", &key),
        ("enable_mtls", &"true".to_string()),
    ] {
        c.insert_json5(&format!("transport/link/tls/{k}"), v)
            .map_err(|e| anyhow!("zenoh config transport/link/tls/{k}: {e}"))?;
    }
    Ok(())
}

/// A free TCP port on loopback (bound and released; good enough for tests and local runs).
pub fn free_loopback_port() -> anyhow::Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").context("binding a loopback port")?;
    Ok(l.local_addr()?.port())
}

/// The link between the sessions of one process ([`loopback_mesh`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum MeshLink {
    /// A Unix socket per session in the temporary directory: no TCP stack on the way
    /// (BENCHMARKS.md, "Settings these figures rest on").
    #[default]
    Unix,
    /// A TCP port per session on loopback, as separate processes on one host link by default.
    Tcp,
}

/// Endpoints for `n` sessions in one process: each listens on its own endpoint (a free loopback
/// port, or a Unix socket of its own) and connects to every session before it, so every pair
/// shares one link.
pub fn loopback_mesh(n: usize, link: MeshLink) -> anyhow::Result<Vec<zenoh::Config>> {
    let endpoints = match link {
        MeshLink::Tcp => (0..n)
            .map(|_| Ok(format!("tcp/127.0.0.1:{}", free_loopback_port()?)))
            .collect::<anyhow::Result<Vec<_>>>()?,
        MeshLink::Unix => unix_socket_paths(&std::env::temp_dir(), n)?
            .into_iter()
            .map(|p| format!("unixsock-stream/{p}"))
            .collect(),
    };
    (0..n)
        .map(|i| {
            let listen = vec![endpoints[i].clone()];
            let connect = endpoints[..i].to_vec();
            let mut c = peer_config(&listen, &connect)?;
            // Every pair already has its link, so gossip is off: with it on, peers that learn
            // of each other dial a second link while the mesh starts, and about 1 start in 12
            // (three climbs at once on this 2-core VM) never got its first reading answered;
            // with it off, none of 54.
            c.insert_json5("scouting/gossip/enabled", "false")
                .map_err(|e| anyhow!("zenoh config scouting/gossip/enabled: {e}"))?;
            Ok(c)
        })
        .collect()
}

/// `n` socket paths in `dir`, unique to this process and call. Zenoh removes each (and its
/// `.lock` file) when its session closes, and takes over one a dead process left.
fn unix_socket_paths(dir: &std::path::Path, n: usize) -> anyhow::Result<Vec<String>> {
    static MESHES: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let mesh = MESHES.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    (0..n)
        .map(|i| {
            let p = dir.join(format!("hwlv-{}-{mesh}-{i}.sock", std::process::id()));
            let s = p
                .to_str()
                .ok_or_else(|| anyhow!("socket path {} is not UTF-8 (TMPDIR)", p.display()))?;
            // sun_path holds 108 bytes with its terminating NUL.
            if s.len() > 107 {
                return Err(anyhow!(
                    "socket path {s} is longer than a Unix socket allows (107 bytes): \
                     set TMPDIR to a shorter directory, or use --mesh tcp"
                ));
            }
            Ok(s.to_string())
        })
        .collect()
}

/// Opens `n` sessions on a [`loopback_mesh`]. TCP ports are picked free, then released before
/// zenoh binds them, so another process may take one in between: a session that cannot bind
/// its port is closed with the others and the mesh is tried again on new ports (5 attempts).
pub async fn open_loopback_mesh(n: usize, link: MeshLink) -> anyhow::Result<Vec<zenoh::Session>> {
    let mut last_error = None;
    for _ in 0..5 {
        let mut sessions = Vec::with_capacity(n);
        let mut failed = None;
        for c in loopback_mesh(n, link)? {
            match zenoh::open(c).await {
                Ok(s) => sessions.push(s),
                Err(e) => {
                    failed = Some(e.to_string());
                    break;
                }
            }
        }
        match failed {
            None => return Ok(sessions),
            Some(e) => {
                for s in sessions {
                    let _ = s.close().await;
                }
                if !e.contains("Address already in use") {
                    return Err(anyhow!("opening a zenoh session: {e}"));
                }
                last_error = Some(e);
            }
        }
    }
    Err(anyhow!(
        "opening {n} zenoh sessions on loopback: no free ports after 5 attempts: {}",
        last_error.unwrap_or_default()
    ))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn a_socket_path_longer_than_unix_allows_is_refused_naming_it() {
        let dir = std::path::PathBuf::from(format!("/tmp/{}", "d".repeat(100)));
        let e = unix_socket_paths(&dir, 2).unwrap_err().to_string();
        assert!(e.contains(&dir.display().to_string()), "{e}");
        assert!(e.contains("TMPDIR") && e.contains("--mesh tcp"), "{e}");
        let short = unix_socket_paths(std::path::Path::new("/tmp"), 2).unwrap();
        assert_eq!(short.len(), 2);
        assert_ne!(short[0], short[1]);
        // Another mesh of the same process gets other paths.
        assert!(!unix_socket_paths(std::path::Path::new("/tmp"), 2)
            .unwrap()
            .contains(&short[0]));
    }

    /// A sample crosses a Unix-socket mesh from its first session to its last, and closing the
    /// sessions leaves no socket or lock file behind.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_unix_mesh_carries_samples_and_leaves_no_file_behind() {
        let configs = loopback_mesh(3, MeshLink::Unix).unwrap();
        let paths: Vec<String> = configs
            .iter()
            .map(|c| {
                let listen = c.get_json("listen/endpoints").unwrap();
                let eps: Vec<String> = serde_json::from_str(&listen).unwrap();
                eps[0].trim_start_matches("unixsock-stream/").to_string()
            })
            .collect();
        let mut sessions = Vec::new();
        for c in configs {
            sessions.push(zenoh::open(c).await.unwrap());
        }
        for p in &paths {
            assert!(std::path::Path::new(p).exists(), "{p} while open");
        }
        let sub = sessions[2]
            .declare_subscriber("hwlv/test/mesh")
            .await
            .unwrap();
        let publisher = sessions[0]
            .declare_publisher("hwlv/test/mesh")
            .await
            .unwrap();
        let got = tokio::time::timeout(std::time::Duration::from_secs(10), async {
            loop {
                publisher.put(vec![7u8; 3]).await.unwrap();
                if let Ok(Some(s)) =
                    tokio::time::timeout(std::time::Duration::from_millis(50), sub.recv_async())
                        .await
                        .map(|r| r.ok())
                {
                    break s.payload().to_bytes().into_owned();
                }
            }
        })
        .await
        .expect("a sample within 10 s");
        assert_eq!(got, vec![7u8; 3]);
        drop((sub, publisher));
        for s in sessions {
            s.close().await.unwrap();
        }
        for p in &paths {
            assert!(!std::path::Path::new(p).exists(), "{p} left behind");
            assert!(
                !std::path::Path::new(&format!("{p}.lock")).exists(),
                "{p}.lock left behind"
            );
        }
    }
}
