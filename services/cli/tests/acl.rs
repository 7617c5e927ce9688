//! The secured router of `deploy/tls/router.json5` (RELIABILITY.md test 7): mutual TLS (over
//! QUIC) with the
//! certificates of `deploy/tls/make-certs.sh`, and access control by certificate name. Only leg
//! control may publish joint targets and only the planner leg commands; a certificate the router
//! does not know may do nothing, and a session without a certificate gets no link. The services
//! themselves run their loop through it unhindered.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::mpsc;
use std::time::Duration;

use hwlv_protocol as proto;
use hwlv_shells::net::{session_config, with_tls, Mode};

mod common;
use common::{free_port, start_router, Guard};

fn deploy() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy")
}

/// Certificates for every identity (and an intruder's, from the same CA) and the shipped router
/// configuration pointed at them and at `port` on loopback.
fn secured_router(dir: &Path, port: u16) -> Guard {
    let certs = dir.join("certs");
    let o = Command::new(deploy().join("tls/make-certs.sh"))
        .arg(&certs)
        .args([
            "router",
            "plant",
            "sensing",
            "leg_control",
            "planner",
            "logger",
            "intruder",
        ])
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "make-certs.sh: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let config = std::fs::read_to_string(deploy().join("tls/router.json5"))
        .unwrap()
        .replace("/etc/hwlv/certs", certs.to_str().unwrap())
        .replace("quic/0.0.0.0:7447", &format!("quic/127.0.0.1:{port}"));
    let file = dir.join("router.json5");
    std::fs::write(&file, config).unwrap();
    start_router(&[std::ffi::OsStr::new("-c"), file.as_os_str()])
}

fn client(dir: &Path, port: u16, name: Option<&str>) -> zenoh::Config {
    let mut c = session_config(Mode::Client, &[], &[format!("quic/localhost:{port}")]).unwrap();
    match name {
        Some(n) => with_tls(&mut c, &dir.join("certs"), n).unwrap(),
        None => {
            // TLS that trusts the CA but shows no certificate of its own.
            let ca = dir.join("certs/ca.pem");
            c.insert_json5(
                "transport/link/tls/root_ca_certificate",
                &serde_json::to_string(ca.to_str().unwrap()).unwrap(),
            )
            .unwrap();
        }
    }
    c.insert_json5("connect/timeout_ms", "3000").unwrap();
    c
}

fn targets(seq: u64) -> proto::Message {
    let robot = proto::RobotId::new("hwlv1").unwrap();
    proto::Message::JointTargets(proto::JointTargets {
        header: proto::Header::new(robot, seq, seq * 1_000_000),
        legs: Default::default(),
    })
}

fn commands(seq: u64) -> proto::Message {
    let robot = proto::RobotId::new("hwlv1").unwrap();
    proto::Message::LegCommands(proto::LegCommands {
        header: proto::Header::new(robot, seq, seq * 1_000_000),
        legs: Default::default(),
        source_seq: seq,
    })
}

#[test]
fn only_leg_control_may_command_the_joints_and_only_the_planner_the_legs() {
    let dir = std::env::temp_dir().join(format!("hwlv-acl-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let port = free_port();
    let _router = secured_router(&dir, port);
    let robot = proto::RobotId::new("hwlv1").unwrap();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        // The plant listens to joint targets, leg control to leg commands.
        let listen = |name: &'static str, stream: proto::Stream| {
            let c = client(&dir, port, Some(name));
            let key = stream.key(&robot);
            async move {
                let s = zenoh::open(c).await.unwrap();
                let (tx, rx) = mpsc::channel::<u64>();
                let sub = s
                    .declare_subscriber(key)
                    .callback(move |sample| {
                        if let Ok(m) = proto::decode(&sample.payload().to_bytes()) {
                            let _ = tx.send(m.header().seq);
                        }
                    })
                    .await
                    .unwrap();
                (s, sub, rx)
            }
        };
        let (_p, _ps, at_plant) = listen("plant", proto::Stream::JointTargets).await;
        let (_l, _ls, at_legs) = listen("leg_control", proto::Stream::LegCommands).await;
        // Each identity tries both streams, each with its own sequence numbers.
        let mut sessions = Vec::new();
        for (k, name) in ["leg_control", "planner", "intruder", "plant"]
            .into_iter()
            .enumerate()
        {
            let s = zenoh::open(client(&dir, port, Some(name))).await.unwrap();
            for i in 0..5 {
                let seq = 100 * k as u64 + i;
                for m in [targets(seq), commands(seq)] {
                    let key = if matches!(m, proto::Message::JointTargets(_)) {
                        proto::Stream::JointTargets.key(&robot)
                    } else {
                        proto::Stream::LegCommands.key(&robot)
                    };
                    s.put(key, proto::encode(&m)).await.unwrap();
                }
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
            sessions.push(s);
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
        let got = |rx: &mpsc::Receiver<u64>| {
            let mut v: Vec<u64> = rx.try_iter().collect();
            v.sort_unstable();
            v
        };
        assert_eq!(
            got(&at_plant),
            vec![0, 1, 2, 3, 4],
            "joint targets from leg control only"
        );
        assert_eq!(
            got(&at_legs),
            vec![100, 101, 102, 103, 104],
            "leg commands from the planner only"
        );
        // No certificate: no link at all.
        let refused = zenoh::open(client(&dir, port, None)).await;
        assert!(
            refused.is_err(),
            "a session without a certificate connected"
        );
    });
    let _ = std::fs::remove_dir_all(&dir);
}

/// The services, each with its own certificate, run the lockstep loop through the secured
/// router as through an open one: no tick missed, the logger's subscriptions and every
/// liveliness token allowed.
#[test]
fn the_services_run_their_loop_through_the_secured_router() {
    let dir = std::env::temp_dir().join(format!("hwlv-acl-loop-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let port = free_port();
    let _router = secured_router(&dir, port);
    let launch = dir.join("host.toml");
    std::fs::write(
        &launch,
        format!(
            "[zenoh]\nmode = \"client\"\nconnect = [\"quic/localhost:{port}\"]\ntls_dir = \"certs\"\n\
             [[service]]\nname = \"plant\"\nargs = [\"--step-height\", \"0.08\", \"--seconds\", \"3\", \"--json\"]\n\
             [[service]]\nname = \"sensing\"\n[[service]]\nname = \"leg_control\"\n\
             [[service]]\nname = \"planner\"\n[[service]]\nname = \"logger\"\n"
        ),
    )
    .unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_hwlv"))
        .arg("launch")
        .arg(&launch)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    let stderr = String::from_utf8_lossy(&o.stderr);
    let report: serde_json::Value = serde_json::from_str(
        stdout
            .lines()
            .last()
            .unwrap_or_else(|| panic!("no report: {stderr}")),
    )
    .unwrap();
    // Interrupted by its --seconds (3 s), not failed: the report says how far it got.
    assert_eq!(report["ticks"], 3000, "{report}\n{stderr}");
    assert_eq!(report["missed_ticks"], 0, "{report}");
    assert!(
        stderr.contains("logger | ") && !stderr.contains("refused a payload"),
        "{stderr}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
