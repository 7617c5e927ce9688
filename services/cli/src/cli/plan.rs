//! `hwlv plan --lift LEG [--bounds paper|kinematic] [--json]`.

use std::io::Write;
use std::time::Instant;

use clap::Args;
use serde_json::{json, Map, Value};

use hwlv_model::{BoundsMode, LegId, RobotModel};

use super::{load_config, Cli, CliError};
use hwlv_cores::planner::{plan_support, SupportPlan};

#[derive(Debug, Args)]
pub struct PlanArgs {
    /// The leg to lift: leg1 (front right), leg2 (front left), leg3 (rear right), leg4 (rear left).
    #[arg(long, value_name = "LEG")]
    pub lift: LegId,
    /// Support x bounds: `paper` or `kinematic` (default: the config's `planner.bounds`).
    #[arg(long, value_name = "MODE")]
    pub bounds: Option<BoundsMode>,
    /// Print one JSON object instead of the report.
    #[arg(long)]
    pub json: bool,
}

/// Legs whose contact moved by more than this are reported as moved.
const MOVED_EPS_M: f64 = 1e-6;

pub fn run(cli: &Cli, args: &PlanArgs, out: &mut dyn Write) -> Result<(), CliError> {
    let config = load_config(cli)?;
    let model = RobotModel::from_config(&config);
    let mode = args.bounds.unwrap_or(config.planner.bounds);
    let start = Instant::now();
    let plan = plan_support(&config, &model, args.lift, mode, &model.nominal_angles())?;
    let plan_us = start.elapsed().as_secs_f64() * 1e6;
    // The optimiser alone, timed on its own (the plan above includes bounds, shift and push).
    let problem = {
        let mut p = hwlv_cores::planner::RedistributionProblem::equal_loads(
            args.lift,
            plan.nominal_contacts_m,
            plan.x_bounds_m,
        );
        p.tolerance_m = config.planner.objective_tolerance_m;
        p
    };
    let start = Instant::now();
    let again = hwlv_cores::planner::optimise(&problem)?;
    let solve_us = start.elapsed().as_secs_f64() * 1e6;
    debug_assert_eq!(again, plan.optimised);

    if args.json {
        let v = to_json(&plan, config.planner.knee_margin_deg, solve_us, plan_us);
        writeln!(out, "{v}")?;
    } else {
        write_report(out, &plan, &config, solve_us, plan_us)?;
    }
    Ok(())
}

fn moved(plan: &SupportPlan) -> Vec<(LegId, f64)> {
    LegId::ALL
        .into_iter()
        .map(|l| (l, plan.optimised.dx_m[l.index()]))
        .filter(|(_, dx)| dx.abs() > MOVED_EPS_M)
        .collect()
}

/// The JSON form: the fields the issue names, plus a few more.
pub fn to_json(plan: &SupportPlan, knee_margin_deg: f64, solve_us: f64, plan_us: f64) -> Value {
    let contacts = |c: &[nalgebra::Point2<f64>; 4]| {
        let mut m = Map::new();
        for l in LegId::ALL {
            m.insert(l.to_string(), json!([c[l.index()].x, c[l.index()].y]));
        }
        Value::Object(m)
    };
    let mut moved_map = Map::new();
    for (l, dx) in moved(plan) {
        moved_map.insert(l.to_string(), json!(dx));
    }
    let mut bounds = Map::new();
    for l in LegId::ALL {
        if l != plan.lifted {
            let (lo, hi) = plan.x_bounds_m[l.index()];
            bounds.insert(l.to_string(), json!([lo, hi]));
        }
    }
    let o = &plan.optimised;
    json!({
        "lift": plan.lifted.to_string(),
        "bounds": plan.bounds_mode.to_string(),
        "knee_margin_deg": knee_margin_deg,
        "x_bounds_m": bounds,
        "nominal": {
            "d_pr_m": plan.nominal_d_pr_m,
            "mos_m": plan.nominal_mos_m,
            "cop_m": [plan.nominal_cop_m.x, plan.nominal_cop_m.y],
            "contacts_m": contacts(&plan.nominal_contacts_m),
        },
        "optimized": {
            "d_pr_m": o.d_pr_m,
            "mos_m": o.mos_m,
            "objective_m": o.objective_m,
            "cop_m": [o.cop_m.x, o.cop_m.y],
            "contacts_m": contacts(&o.contacts_m),
            "moved": moved_map,
            "socp_count": o.socp_count,
        },
        "chassis_shift_m": [plan.shift.shift_m.x, plan.shift.shift_m.y],
        "chassis_rise_m": plan.shift.rise_m,
        "abduction_margin_deg": plan.abduction_margin_deg,
        "chassis_shift_paper_m": [o.cop_m.x, o.cop_m.y],
        "max_push_n": plan.push.max_push_n,
        "climb_force_x_n": plan.climb_force_x_n,
        "solve_us": solve_us,
        "plan_us": plan_us,
    })
}

fn write_report(
    out: &mut dyn Write,
    plan: &SupportPlan,
    config: &hwlv_model::Config,
    solve_us: f64,
    plan_us: f64,
) -> std::io::Result<()> {
    let o = &plan.optimised;
    let bounds_note = match plan.bounds_mode {
        BoundsMode::Paper => "paper: nominal x is the outer limit".to_string(),
        BoundsMode::Kinematic => format!(
            "kinematic: reachable x at the ankle height, knee ≥ {}° from straight",
            config.planner.knee_margin_deg
        ),
    };
    writeln!(out, "Lift {}; support x bounds {bounds_note}", plan.lifted)?;
    writeln!(out)?;
    writeln!(
        out,
        "{:<8} {:>22} {:>22} {:>22} {:>10}",
        "leg", "x bounds [m]", "nominal (x, y) [m]", "optimised (x, y) [m]", "dx [m]"
    )?;
    for l in LegId::ALL {
        let i = l.index();
        let (n, p) = (plan.nominal_contacts_m[i], o.contacts_m[i]);
        let b = if l == plan.lifted {
            "lifted".to_string()
        } else {
            format!(
                "[{:+.5}, {:+.5}]",
                plan.x_bounds_m[i].0, plan.x_bounds_m[i].1
            )
        };
        writeln!(
            out,
            "{:<8} {:>22} {:>22} {:>22} {:>+10.5}",
            l.to_string(),
            b,
            format!("({:+.5}, {:+.5})", n.x, n.y),
            format!("({:+.5}, {:+.5})", p.x, p.y),
            o.dx_m[i]
        )?;
    }
    writeln!(out)?;
    writeln!(
        out,
        "{:<10} {:>10} {:>10} {:>22}",
        "", "D_pr [m]", "MoS [m]", "CoP (x, y) [m]"
    )?;
    writeln!(
        out,
        "{:<10} {:>10.5} {:>10.5} {:>22}",
        "nominal",
        plan.nominal_d_pr_m,
        plan.nominal_mos_m,
        format!(
            "({:+.5}, {:+.5})",
            plan.nominal_cop_m.x, plan.nominal_cop_m.y
        )
    )?;
    writeln!(
        out,
        "{:<10} {:>10.5} {:>10.5} {:>22}",
        "optimised",
        o.d_pr_m,
        o.mos_m,
        format!("({:+.5}, {:+.5})", o.cop_m.x, o.cop_m.y)
    )?;
    writeln!(out)?;
    let moved = moved(plan);
    if moved.is_empty() {
        writeln!(out, "No support leg moves.")?;
    } else {
        let list: Vec<String> = moved
            .iter()
            .map(|(l, dx)| format!("{l} by {dx:+.5} m"))
            .collect();
        writeln!(out, "Moves along x: {}.", list.join(", "))?;
    }
    writeln!(
        out,
        "Chassis travel {:.2}× less and MoS {:.2}× more than at the nominal contacts.",
        plan.nominal_d_pr_m / o.d_pr_m,
        o.mos_m / plan.nominal_mos_m
    )?;
    let s = plan.shift.shift_m;
    writeln!(
        out,
        "Chassis shift (whole-robot CoG over the CoP): ({:+.5}, {:+.5}) m, |{:.5}| m (paper, chassis centre over the CoP: {:.5} m).",
        s.x,
        s.y,
        s.norm(),
        o.d_pr_m
    )?;
    if plan.shift.rise_m > 0.0 {
        writeln!(
            out,
            "The chassis rises {:.3} m with the shift: every support leg's abduction ends {}° inside its limits.",
            plan.shift.rise_m, plan.abduction_margin_deg
        )?;
    }
    writeln!(
        out,
        "Max free-leg push with locked wheels (μ = {}): {:.2} N; f_x,desired = {:.2} N.",
        config.environment.ground_friction, plan.push.max_push_n, plan.climb_force_x_n
    )?;
    writeln!(
        out,
        "Optimiser: {:.0} µs ({} SOCPs); whole plan {:.0} µs.",
        solve_us, o.socp_count, plan_us
    )?;
    Ok(())
}
