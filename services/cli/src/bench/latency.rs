//! The control latency in realtime, beside a relay ring of the loop's payloads over zenoh and
//! the loop's compute alone.

use super::*;

/// The control latency in realtime, three ways in one run, µs:
/// - the services over zenoh in one process, realtime, `seconds` of driving toward a step: from
///   the plant publishing a reading to it receiving the joint targets that reading caused;
/// - zenoh alone: the same three hops (plant → sensing → leg control → plant) as a relay ring of
///   three sessions on the same loopback mesh, with payloads of the loop's own sizes, at the
///   control rate: the transport's limit;
/// - the services' compute on that path (sensing's step and leg control's step), per tick.
pub fn latency_cases(config: &Config, seconds: f64) -> Result<Vec<CaseResult>, CliError> {
    use hwlv_shells::clock::Clock;
    use hwlv_shells::in_process::{run_in_process, InProcess, Interrupt};
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let terrain = hwlv_sim::Terrain::step_ahead(config, 0.12, 0.3);
    let (report, _) = rt.block_on(run_in_process(
        config,
        config,
        &terrain,
        InProcess::new(seconds, Clock::Realtime),
        None,
        &Interrupt::new(),
        &None,
    ))?;
    let us: Vec<f64> = report.control_latency_s.iter().map(|s| s * 1e6).collect();
    let mut out = vec![CaseResult::from_samples(
        "control latency, realtime services (reading → its targets)",
        us,
        Some(1000.0),
    )];
    let sizes = loop_payload_sizes(config)?;
    let trips = (seconds / config.sim.time_step_s).round() as usize;
    let rtt = rt.block_on(relay_ring(sizes, trips, config.sim.time_step_s))?;
    out.push(CaseResult::from_samples(
        &format!(
            "zenoh alone: 3-hop relay ring, {}/{}/{} B, control rate",
            sizes[0], sizes[1], sizes[2]
        ),
        rtt,
        None,
    ));
    out.push(loop_compute_case(config, 3000)?);
    Ok(out)
}

/// The latency targets against the cases of [`latency_cases`]: p99 at most 1.5 ×
/// zenoh's own (the relay ring) plus the services' compute, and below 1 ms.
pub(super) fn latency_verdict(cases: &[CaseResult]) -> serde_json::Value {
    let [loop_, ring, compute] = cases else {
        return serde_json::Value::Null;
    };
    let bound = 1.5 * ring.p99_us + compute.p99_us;
    let within = loop_.p99_us <= bound;
    let below_1ms = loop_.p99_us < 1000.0;
    let summary = format!(
        "control latency p99 {:.0} µs against 1.5 × zenoh's {:.0} µs + compute {:.0} µs = {:.0} µs: \
         {}; below 1 ms: {}; p50 {:.0} µs = {:.2} × zenoh's p50",
        loop_.p99_us,
        ring.p99_us,
        compute.p99_us,
        bound,
        if within { "met" } else { "NOT met" },
        if below_1ms { "yes" } else { "NO" },
        loop_.p50_us,
        loop_.p50_us / ring.p50_us
    );
    serde_json::json!({
        "bound_us": bound,
        "within_bound": within,
        "below_1ms": below_1ms,
        "summary": summary,
    })
}

/// The encoded sizes of a reading, a sensing state and joint targets of the default climb.
pub(super) fn loop_payload_sizes(config: &Config) -> Result<[usize; 3], CliError> {
    use hwlv_shells::direct::run_direct_observed;
    let terrain = hwlv_sim::Terrain::step_ahead(config, 0.12, 0.3);
    let mut sizes = [0; 3];
    run_direct_observed(config, config, &terrain, 0.01, 0.0, |m| {
        sizes = [
            proto::encode(&proto::Message::SensorReadings(m.readings.clone())).len(),
            proto::encode(&proto::Message::SensingState(m.sensing.clone())).len(),
            proto::encode(&proto::Message::JointTargets(m.targets.clone())).len(),
        ];
    })?;
    Ok(sizes)
}

/// Round trips of a three-hop relay ring over zenoh on the loopback mesh (three sessions, each
/// forwarding on receipt, express, as the services publish), one every `period_s`, µs.
pub(super) async fn relay_ring(
    sizes: [usize; 3],
    trips: usize,
    period_s: f64,
) -> anyhow::Result<Vec<f64>> {
    use zenoh::qos::CongestionControl;
    let sessions = hwlv_shells::net::open_loopback_mesh(3, Default::default()).await?;
    let key = |i: usize| format!("hwlv/bench/ring/{i}");
    let declare = |s: &zenoh::Session, k: String| {
        let s = s.clone();
        async move {
            s.declare_publisher(k)
                .congestion_control(CongestionControl::Block)
                .express(true)
                .await
                .map_err(|e| anyhow::anyhow!("declaring a ring publisher: {e}"))
        }
    };
    // Hops 2 and 3 forward the trip's number (the first 8 bytes) in a payload of their size.
    let mut keep = Vec::new();
    for hop in 1..3 {
        let out = declare(&sessions[hop], key(hop + 1)).await?;
        let size = sizes[hop];
        let sub = sessions[hop]
            .declare_subscriber(key(hop))
            .callback(move |sample| {
                let mut p = sample.payload().to_bytes().into_owned();
                p.resize(size, 0);
                let _ = futures_put(&out, p);
            })
            .await
            .map_err(|e| anyhow::anyhow!("declaring a ring subscriber: {e}"))?;
        keep.push(sub);
    }
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel::<(Instant, u64)>();
    let back = sessions[0]
        .declare_subscriber(key(3))
        .callback(move |sample| {
            let p = sample.payload().to_bytes();
            let mut n = [0u8; 8];
            n.copy_from_slice(&p[..8]);
            let _ = tx.send((Instant::now(), u64::from_le_bytes(n)));
        })
        .await
        .map_err(|e| anyhow::anyhow!("declaring the ring's return: {e}"))?;
    let first = declare(&sessions[0], key(1)).await?;
    // Until the ring is matched all the way round.
    let deadline = Instant::now() + std::time::Duration::from_secs(10);
    loop {
        let mut p = vec![0u8; sizes[0]];
        p[..8].copy_from_slice(&u64::MAX.to_le_bytes());
        first.put(p).await.map_err(|e| anyhow::anyhow!("{e}"))?;
        if tokio::time::timeout(std::time::Duration::from_millis(20), rx.recv())
            .await
            .is_ok()
        {
            break;
        }
        if Instant::now() > deadline {
            anyhow::bail!("the relay ring did not close within 10 s");
        }
    }
    while rx.try_recv().is_ok() {}
    let mut sent = vec![None; trips];
    let mut rtt = Vec::with_capacity(trips);
    let mut pace = tokio::time::interval(std::time::Duration::from_secs_f64(period_s));
    for k in 0..trips {
        pace.tick().await;
        let mut p = vec![0u8; sizes[0]];
        p[..8].copy_from_slice(&(k as u64).to_le_bytes());
        sent[k] = Some(Instant::now());
        first.put(p).await.map_err(|e| anyhow::anyhow!("{e}"))?;
        while let Ok((t, n)) = rx.try_recv() {
            if let Some(Some(s)) = sent.get(n as usize) {
                rtt.push(t.saturating_duration_since(*s).as_secs_f64() * 1e6);
            }
        }
    }
    tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    while let Ok((t, n)) = rx.try_recv() {
        if let Some(Some(s)) = sent.get(n as usize) {
            rtt.push(t.saturating_duration_since(*s).as_secs_f64() * 1e6);
        }
    }
    drop((keep, back));
    for s in sessions {
        s.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    Ok(rtt)
}

/// A put from inside a subscriber's callback (zenoh's publisher resolves synchronously).
pub(super) fn futures_put(p: &zenoh::pubsub::Publisher<'_>, payload: Vec<u8>) -> zenoh::Result<()> {
    use zenoh::Wait;
    p.put(payload).wait()
}

/// Sensing's step and leg control's step on one state, per tick of the default climb: the
/// compute on the loop's critical path, µs.
pub(super) fn loop_compute_case(config: &Config, ticks: usize) -> Result<CaseResult, CliError> {
    use hwlv_cores::leg_control::{CommandPairing, LegControl};
    use hwlv_cores::planner::GaitPlanner;
    use hwlv_cores::sensing::Sensing;
    let terrain = hwlv_sim::Terrain::step_ahead(config, 0.12, 0.3);
    let mut plant = hwlv_sim::Plant::new(config, &terrain)?;
    let mut sensing = Sensing::new(config);
    let mut planner = GaitPlanner::new(config)?;
    let mut control = LegControl::new(config);
    let mut pairing = CommandPairing::default();
    let dt = plant.time_step_s();
    let mut us = Vec::with_capacity(ticks);
    for _ in 0..ticks {
        let readings = plant.sensors();
        let t0 = Instant::now();
        let s = black_box(sensing.step(&readings));
        let sensing_us = t0.elapsed().as_secs_f64() * 1e6;
        let (cmds, _) = planner.step(&s);
        pairing.push_state(s);
        pairing.push_commands(cmds);
        let Some((s, c)) = pairing.answerable() else {
            continue;
        };
        let t1 = Instant::now();
        let t = black_box(control.step(&s, &c, dt));
        us.push(sensing_us + t1.elapsed().as_secs_f64() * 1e6);
        plant.set_targets(&t.legs);
        plant.step();
    }
    Ok(CaseResult::from_samples(
        "compute on the loop's path (sensing + leg control step)",
        us,
        None,
    ))
}
