//! The plant's step against the MuJoCo anchor: the same robot, exported from the same model.

use super::*;

/// The plant's step, standing braked and pressing a 0.16 m step face with the wheels at
/// 2 rad/s: the two scenes of the MuJoCo anchor ([`mujoco_anchor`]).
pub fn plant_cases(config: &Config, steps: usize) -> Result<Vec<CaseResult>, CliError> {
    use hwlv_sim::{Plant, Terrain};
    let mut out = Vec::new();
    let dt_us = config.sim.time_step_s * 1e6;
    for (name, step_face) in [("standing", None), ("pressing a 0.16 m step", Some(0.5))] {
        let terrain = match step_face {
            Some(x) => Terrain::with_step(config.terrain.ground_size_m, x, 0.16, 1.0),
            None => Terrain::flat(config.terrain.ground_size_m),
        };
        let mut plant = Plant::new(config, &terrain)?;
        let q = plant.model().nominal_angles();
        let wheel = match step_face {
            Some(_) => proto::WheelCommand::Velocity { rad_s: 2.0 },
            None => proto::WheelCommand::Brake,
        };
        let targets: [proto::LegJointTarget; 4] = std::array::from_fn(|i| proto::LegJointTarget {
            position_rad: [q[i][0], q[i][1], q[i][2]],
            velocity_rad_s: [0.0; 3],
            wheel: wheel.clone(),
        });
        // Settle (and reach the face) before timing, as the anchor does.
        let warm = (5.0 / config.sim.time_step_s) as usize;
        for _ in 0..warm {
            plant.set_targets(&targets);
            plant.step();
        }
        let us = time_each(steps, || {
            plant.set_targets(&targets);
            plant.step();
        });
        let mut r = CaseResult::from_samples(
            &format!("plant step, {name} ({:.0} µs of sim time)", dt_us),
            us,
            None,
        );
        r.real_time_factor = Some(dt_us / r.p50_us);
        out.push(r);
    }
    Ok(out)
}

/// Runs the MuJoCo anchor (`hwlv_model::export::MUJOCO_ANCHOR_PY`, or `script` when given) on
/// this configuration's robot, exported as MJCF; `Err` with the reason when it cannot run.
pub fn mujoco_anchor(
    config: &Config,
    script: Option<&std::path::Path>,
) -> Result<serde_json::Value, String> {
    use std::io::Write as _;
    if let Some(s) = script.filter(|s| !s.exists()) {
        return Err(format!("{} not found", s.display()));
    }
    let dir = std::env::temp_dir().join(format!("hwlv-anchor-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let mjcf = dir.join("robot.xml");
    let result = (|| {
        std::fs::write(&mjcf, hwlv_model::export::mjcf(config))
            .map_err(|e| format!("{}: {e}", mjcf.display()))?;
        let mut cmd = std::process::Command::new("python3");
        match script {
            Some(s) => cmd.arg(s),
            None => cmd.arg("-"),
        };
        cmd.arg("--mjcf")
            .arg(&mjcf)
            .args(["--json", "--steps", "20000"])
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped());
        let mut child = cmd
            .spawn()
            .map_err(|e| format!("cannot run python3: {e}"))?;
        let stdin = child.stdin.take();
        if script.is_none() {
            let mut stdin = stdin.ok_or("python3 has no standard input")?;
            stdin
                .write_all(hwlv_model::export::MUJOCO_ANCHOR_PY.as_bytes())
                .map_err(|e| format!("writing the anchor script to python3: {e}"))?;
        }
        let out = child
            .wait_with_output()
            .map_err(|e| format!("python3: {e}"))?;
        if !out.status.success() {
            let err = String::from_utf8_lossy(&out.stderr);
            let last = err.lines().last().unwrap_or("").to_string();
            return Err(format!(
                "the anchor failed ({last}); `pip install mujoco` provides it"
            ));
        }
        serde_json::from_slice(&out.stdout).map_err(|e| format!("unreadable anchor output: {e}"))
    })();
    let _ = std::fs::remove_dir_all(&dir);
    result
}
