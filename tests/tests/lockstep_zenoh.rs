//! The services over zenoh in lockstep, four sessions peer to peer on loopback: the same gait as
//! the direct loop of the same cores, event for event, at the same sim times.
#![allow(clippy::unwrap_used)]

use std::time::Duration;

use hwlv_services::distributed::{run_direct, run_lockstep};
use hwlv_sim::{Config, Terrain};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn distributed_lockstep_matches_the_direct_loop() {
    let c = Config::default();
    let terrain = Terrain::with_step(c.terrain.ground_size_m, 0.5, 0.08, 2.0);
    let seconds = 6.0;
    let t0 = std::time::Instant::now();
    let direct = run_direct(&c, &terrain, seconds, 0.0).unwrap().report;
    let direct_wall = t0.elapsed().as_secs_f64();
    let report = tokio::time::timeout(
        Duration::from_secs(240),
        run_lockstep(&c, &terrain, seconds, Duration::from_millis(500)),
    )
    .await
    .expect("the lockstep run finished in time")
    .unwrap();
    assert_eq!(
        report.missed_ticks, 0,
        "lockstep must not miss ticks on loopback"
    );
    assert_eq!(report.ticks, direct.ticks);
    let ticks = |r: &hwlv_services::distributed::RunReport| -> Vec<(u64, hwlv_protocol::Phase)> {
        r.phases
            .iter()
            .map(|p| ((p.t_s * 1e3).round() as u64, p.phase))
            .collect()
    };
    let direct_phases = ticks(&direct);
    let distributed = ticks(&report);
    assert!(direct_phases.len() >= 3, "{direct_phases:?}");
    assert_eq!(distributed, direct_phases, "same phases at the same ticks");
    eprintln!(
        "lockstep over zenoh: {} ticks in {:.2} s wall ({:.2}× real time); direct loop {:.2} s ({:.2}× real time); overhead {:.2}×",
        report.ticks,
        report.wall_time_s,
        report.sim_time_s / report.wall_time_s,
        direct_wall,
        seconds / direct_wall,
        report.wall_time_s / direct_wall
    );
}
