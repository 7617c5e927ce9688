//! Three hosts as Linux network namespaces joined by veth links: host A runs the
//! router and the plant, host B sensing and leg control, host C the planner and the logger, each
//! host under its own `hwlv launch` and each service its own process. The climb succeeds and the
//! recording has every tick; host B's link is cut for 300 ms while the first leg climbs, and the
//! robot holds and then goes on.
//!
//! Needs root (`ip netns`; CI runs as root). Run as another user it says so and passes without
//! running, since it cannot make the hosts.
#![allow(clippy::unwrap_used)]

use std::io::Read;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use hwlv_protocol as proto;

mod common;
use common::{stderr_lines as log_of, watch_status, Guard};

fn ip(args: &[&str]) {
    let o = Command::new("ip").args(args).output().unwrap();
    assert!(
        o.status.success(),
        "ip {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&o.stderr)
    );
}

/// The namespaces of one test run, deleted (with their veth links) when dropped.
struct Hosts {
    names: [String; 3],
}

impl Drop for Hosts {
    fn drop(&mut self) {
        for n in &self.names {
            let _ = Command::new("ip").args(["netns", "del", n]).output();
        }
    }
}

fn is_root() -> bool {
    Command::new("id")
        .arg("-u")
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim() == "0")
        .unwrap_or(false)
}

/// Hosts A, B, C; links A–B (10.77.1.0/24), A–C (10.77.2.0/24) and, for the test itself to
/// watch, this namespace–A (10.77.3.0/24). Returns the hosts and the name of B's end of A–B.
fn make_hosts() -> (Hosts, String) {
    let id = std::process::id() % 100_000;
    let names = [
        format!("hwlv{id}a"),
        format!("hwlv{id}b"),
        format!("hwlv{id}c"),
    ];
    let hosts = Hosts {
        names: names.clone(),
    };
    let [a, b, c] = &names;
    for n in &names {
        ip(&["netns", "add", n]);
        ip(&["-n", n, "link", "set", "lo", "up"]);
    }
    let link = |here: &str, there: Option<&str>, near: &str, far: &str, net: u8| {
        ip(&["link", "add", near, "type", "veth", "peer", "name", far]);
        ip(&["link", "set", near, "netns", here]);
        ip(&[
            "-n",
            here,
            "addr",
            "add",
            &format!("10.77.{net}.1/24"),
            "dev",
            near,
        ]);
        ip(&["-n", here, "link", "set", near, "up"]);
        match there {
            Some(t) => {
                ip(&["link", "set", far, "netns", t]);
                ip(&[
                    "-n",
                    t,
                    "addr",
                    "add",
                    &format!("10.77.{net}.2/24"),
                    "dev",
                    far,
                ]);
                ip(&["-n", t, "link", "set", far, "up"]);
            }
            None => {
                ip(&["addr", "add", &format!("10.77.{net}.2/24"), "dev", far]);
                ip(&["link", "set", far, "up"]);
            }
        }
    };
    let b_end = format!("hv{id}ba");
    link(a, Some(b), &format!("hv{id}ab"), &b_end, 1);
    link(a, Some(c), &format!("hv{id}ac"), &format!("hv{id}ca"), 2);
    link(a, None, &format!("hv{id}ar"), &format!("hv{id}ra"), 3);
    (hosts, b_end)
}

fn launch_in(host: &str, file: &std::path::Path) -> Guard {
    Guard(
        Command::new("ip")
            .args(["netns", "exec", host, env!("CARGO_BIN_EXE_hwlv"), "launch"])
            .arg(file)
            // The state files beside the launch files, in the test's own directory.
            .arg("--run-dir")
            .arg(file.parent().unwrap())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    )
}

#[test]
fn three_hosts_climb_and_hold_through_a_cut_link() {
    if !is_root() {
        eprintln!("three_hosts_climb_and_hold_through_a_cut_link: not root, cannot make network namespaces; not run");
        return;
    }
    let dir = std::env::temp_dir().join(format!("hwlv-hosts-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (hosts, b_end) = make_hosts();
    let [a, b, c] = hosts.names.clone();
    let scenario = r#""--step-height", "0.08""#;
    let file = |name: &str, connect: &str, services: &str| {
        let p = dir.join(name);
        std::fs::write(
            &p,
            format!("[zenoh]\nmode = \"client\"\nconnect = [\"tcp/{connect}:7447\"]\n{services}"),
        )
        .unwrap();
        p
    };
    let rrd = dir.join("climb.rrd");
    let host_a = file(
        "host-a.toml",
        "127.0.0.1",
        &format!(
            "[[service]]\nname = \"router\"\nlisten = [\"tcp/0.0.0.0:7447\"]\n\
             [[service]]\nname = \"plant\"\nargs = [{scenario}, \"--seconds\", \"400\", \"--json\"]\n"
        ),
    );
    let host_b = file(
        "host-b.toml",
        "10.77.1.1",
        "[[service]]\nname = \"sensing\"\n[[service]]\nname = \"leg_control\"\nstate = \"leg_control.json\"\n",
    );
    let host_c = file(
        "host-c.toml",
        "10.77.2.1",
        &format!(
            "[[service]]\nname = \"planner\"\nstate = \"planner.json\"\n\
             [[service]]\nname = \"logger\"\nargs = [{scenario}, \"--out\", \"{}\", \"--json\"]\n",
            rrd.display()
        ),
    );
    let mut launch_b = launch_in(&b, &host_b);
    let mut launch_c = launch_in(&c, &host_c);
    let log_b = log_of(&mut launch_b);
    let log_c = log_of(&mut launch_c);
    let mut launch_a = launch_in(&a, &host_a);
    let log_a = log_of(&mut launch_a);

    // Watch the planner's status from this namespace, through host A's router.
    let watch = watch_status("tcp/10.77.3.1:7447");
    let rx = &watch.rx;
    // Cut host B's link for 300 ms once the first leg climbs.
    let t0 = Instant::now();
    let cut_at = loop {
        if let Ok(Some(status)) = launch_a.0.try_wait() {
            panic!(
                "host A's launch ended ({status}) before the climb: {:?} {:?} {:?}",
                log_a.lock().unwrap(),
                log_b.lock().unwrap(),
                log_c.lock().unwrap()
            );
        }
        assert!(t0.elapsed() < Duration::from_secs(300), "no climb");
        let Ok(st) = rx.recv_timeout(Duration::from_secs(1)) else {
            continue;
        };
        if st.phase == proto::Phase::Climbing {
            break st.header.sim_time_ns as f64 * 1e-9;
        }
    };
    ip(&["-n", &b, "link", "set", &b_end, "down"]);
    std::thread::sleep(Duration::from_millis(300));
    ip(&["-n", &b, "link", "set", &b_end, "up"]);
    eprintln!("cut host B's link for 300 ms at {cut_at:.3} s");

    let mut stdout = String::new();
    launch_a
        .0
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut stdout)
        .unwrap();
    let status = launch_a.0.wait().unwrap();
    let logs = || {
        format!(
            "A: {:?}\nB: {:?}\nC: {:?}",
            log_a.lock().unwrap(),
            log_b.lock().unwrap(),
            log_c.lock().unwrap()
        )
    };
    assert!(status.success(), "{stdout}\n{}", logs());
    // Stop hosts B and C as an operator would; the logger closes its recording.
    for g in [&launch_b, &launch_c] {
        let pid = rustix::process::Pid::from_raw(g.0.id() as i32).unwrap();
        rustix::process::kill_process(pid, rustix::process::Signal::TERM).unwrap();
    }
    assert!(launch_b.0.wait().unwrap().success(), "{}", logs());
    assert!(launch_c.0.wait().unwrap().success(), "{}", logs());

    let report: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    eprintln!(
        "three hosts: success {}, {} legs, {:.1} s simulated in {:.1} s, {} missed ticks, {} barriers, longest wait {:.3} s, least MoS {}",
        report["success"],
        report["legs_climbed"],
        report["sim_time_s"].as_f64().unwrap(),
        report["wall_time_s"].as_f64().unwrap(),
        report["missed_ticks"],
        report["barriers"],
        report["longest_wait_s"].as_f64().unwrap(),
        report["min_mos_m"]
    );
    assert_eq!(report["success"], true, "{report}");
    assert_eq!(report["legs_climbed"], 4);
    assert!(report["min_mos_m"].as_f64().unwrap() > 0.02, "{report}");
    // The loop stood still through the cut (lockstep: sim time waits for the answers).
    assert!(
        report["longest_wait_s"].as_f64().unwrap() >= 0.25,
        "{report}"
    );
    // The recording has every tick.
    let o = Command::new(env!("CARGO_BIN_EXE_hwlv"))
        .args(["inspect", "--json"])
        .arg(&rrd)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rec: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let rows = rec["entities"]["world/hwlv1/chassis"]["rows"]
        .as_u64()
        .unwrap();
    eprintln!(
        "recording: {rows} chassis rows for {} ticks, complete {}",
        report["ticks"], rec["complete"]
    );
    assert_eq!(rec["complete"], true);
    assert_eq!(Some(rows), report["ticks"].as_u64());
    drop(hosts);
    let _ = std::fs::remove_dir_all(&dir);
}
