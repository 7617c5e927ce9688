//! `hwlv router`: a zenoh session in router mode, so that no separate zenoh install is needed
//! to join the services of several hosts. It takes the same JSON5 configuration as `zenohd -c`
//! (`deploy/zenoh/router.json5`), or listens on `--listen` endpoints with multicast scouting
//! off. It runs until SIGINT or SIGTERM.

use std::io::Write;
use std::path::PathBuf;

use anyhow::anyhow;
use clap::Args;

use super::common::runtime;
use super::{bad_input, CliError};

#[derive(Debug, Args)]
pub struct RouterArgs {
    /// A zenoh router configuration (JSON5), as for `zenohd -c`.
    #[arg(short = 'c', long = "zenoh-config", value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// Endpoints to listen on (repeatable; without `-c`). Default: tcp/0.0.0.0:7447.
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Other routers to connect to (repeatable; without `-c`).
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Mutual TLS with `ca.pem`, `router.pem` and `router-key.pem` in DIR (without `-c`; access
    /// control needs a file: `deploy/tls/router.json5`).
    #[arg(long, value_name = "DIR")]
    pub tls_dir: Option<PathBuf>,
}

/// The router's zenoh configuration.
fn config(args: &RouterArgs) -> Result<zenoh::Config, CliError> {
    if let Some(path) = &args.zenoh_config {
        if !args.listen.is_empty() || !args.connect.is_empty() || args.tls_dir.is_some() {
            return Err(bad_input(anyhow!(
                "-c {} and --listen/--connect/--tls-dir: those settings go in the file",
                path.display()
            )));
        }
        let c = zenoh::Config::from_file(path)
            .map_err(|e| bad_input(anyhow!("zenoh configuration {}: {e}", path.display())))?;
        return Ok(c);
    }
    let listen = if args.listen.is_empty() {
        vec!["tcp/0.0.0.0:7447".to_string()]
    } else {
        args.listen.clone()
    };
    let mut c =
        hwlv_shells::net::session_config(hwlv_shells::net::Mode::Router, &listen, &args.connect)
            .map_err(bad_input)?;
    if let Some(dir) = &args.tls_dir {
        hwlv_shells::net::with_tls(&mut c, dir, "router").map_err(bad_input)?;
    }
    Ok(c)
}

pub fn run(args: &RouterArgs, out: &mut dyn Write) -> Result<(), CliError> {
    let c = config(args)?;
    let rt = runtime()?;
    rt.block_on(async {
        let session = zenoh::open(c)
            .await
            .map_err(|e| anyhow!("opening the router session: {e}"))?;
        writeln!(out, "router {} up", session.zid())?;
        out.flush()?;
        super::service::shutdown_signal().await?;
        session
            .close()
            .await
            .map_err(|e| anyhow!("closing the router session: {e}"))?;
        Ok(())
    })
}
