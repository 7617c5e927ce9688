//! Zenoh sessions for the services: peer mode on explicit endpoints, multicast scouting off, so
//! nothing leaves the machine unless the endpoints say so.

use anyhow::{anyhow, Context};

/// A zenoh peer configuration listening on `listen` and connecting to `connect`, with zenoh's
/// default (universal) unicast transport. The low-latency transport was faster (BENCHMARKS.md)
/// but 2 of about 8 starts never completed their links, so it is not used.
pub fn peer_config(listen: &[String], connect: &[String]) -> anyhow::Result<zenoh::Config> {
    let mut c = zenoh::Config::default();
    let json = |v: &[String]| serde_json::to_string(v).unwrap_or_else(|_| "[]".into());
    let set = |c: &mut zenoh::Config, key: &str, value: &str| {
        c.insert_json5(key, value)
            .map_err(|e| anyhow!("zenoh config `{key}` = {value}: {e}"))
    };
    set(&mut c, "mode", "\"peer\"")?;
    set(&mut c, "scouting/multicast/enabled", "false")?;
    set(&mut c, "listen/endpoints", &json(listen))?;
    set(&mut c, "connect/endpoints", &json(connect))?;
    Ok(c)
}

/// A free TCP port on loopback (bound and released; good enough for tests and local runs).
pub fn free_loopback_port() -> anyhow::Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").context("binding a loopback port")?;
    Ok(l.local_addr()?.port())
}

/// Endpoints for `n` sessions in one process: each listens on its own loopback port and
/// connects to every session before it, so every pair shares one link.
pub fn loopback_mesh(n: usize) -> anyhow::Result<Vec<zenoh::Config>> {
    let ports = (0..n)
        .map(|_| free_loopback_port())
        .collect::<anyhow::Result<Vec<_>>>()?;
    let endpoint = |p: u16| format!("tcp/127.0.0.1:{p}");
    (0..n)
        .map(|i| {
            let listen = vec![endpoint(ports[i])];
            let connect: Vec<String> = ports[..i].iter().map(|p| endpoint(*p)).collect();
            peer_config(&listen, &connect)
        })
        .collect()
}
