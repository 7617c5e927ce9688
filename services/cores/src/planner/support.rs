//! The support plan for lifting one leg: x bounds, the optimised contacts (section V.A), the
//! leg-mass-aware chassis shift, and the push limit of the free leg.

use nalgebra::{Point2, Point3, Vector2, Vector3};

use hwlv_model::kinematics::JointAngles;
use hwlv_model::{BoundsMode, Config, LegId, RobotModel};

use super::friction::{max_push, PushError, PushLimit, PushProblem};
use super::redistribution::{optimise, Redistribution, RedistributionError, RedistributionProblem};

/// Why a support plan failed.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum SupportError {
    #[error("{leg}: no reachable x at its current ankle height with a {margin_deg}° knee margin")]
    NoReach { leg: LegId, margin_deg: f64 },
    #[error(transparent)]
    Redistribution(#[from] RedistributionError),
    #[error("leg-mass-aware shift: {0}")]
    Shift(String),
    #[error(transparent)]
    Push(#[from] PushError),
}

/// The x bounds of each leg for the given mode, from the ankles' current positions in {P}.
///
/// `paper`: the nominal x is the outer limit and 0 the inner one. `kinematic`: the reachable x
/// range at the ankle's current height and lateral position, `knee_margin_rad` from straight.
pub fn x_bounds(
    model: &RobotModel,
    mode: BoundsMode,
    ankles_in_platform: &[Point3<f64>; 4],
    knee_margin_rad: f64,
) -> Result<[(f64, f64); 4], SupportError> {
    let mut out = [(0.0, 0.0); 4];
    for leg in LegId::ALL {
        let a = ankles_in_platform[leg.index()];
        out[leg.index()] = match mode {
            BoundsMode::Paper => {
                let nominal = model.leg(leg).ankle_in_platform(&model.leg(leg).nominal).x;
                (nominal.min(0.0), nominal.max(0.0))
            }
            BoundsMode::Kinematic => model
                .leg(leg)
                .reachable_x_range(&a, knee_margin_rad)
                .ok_or(SupportError::NoReach {
                    leg,
                    margin_deg: knee_margin_rad.to_degrees(),
                })?,
        };
    }
    Ok(out)
}

/// The chassis shift that puts the whole robot's CoG (chassis, every leg link and wheel at its
/// pose) over `target_cop` (in {P} axes at the current chassis centre, level chassis).
///
/// Support ankles stay on the ground while the chassis moves, so their joint angles change with
/// the shift; the lifted leg keeps its angles. Solved by fixed-point iteration (the legs are
/// light, so it contracts fast). A support leg that cannot reach its contact after the shift
/// keeps its last reachable angles for the CoG and is listed in
/// [`MassAwareShift::unreachable`], as is one whose abduction ends within
/// `margins.abduction_rad` of its limits. The chassis rises by `rise_m` with the shift.
pub fn mass_aware_shift(
    model: &RobotModel,
    lifted: LegId,
    ankles_in_platform: &[Point3<f64>; 4],
    angles_now: &[JointAngles; 4],
    target_cop: &Point2<f64>,
    margins: Margins,
    rise_m: f64,
) -> Result<MassAwareShift, SupportError> {
    let (knee_margin_rad, abduction_margin_rad) = (margins.knee_rad, margins.abduction_rad);
    let mut shift = target_cop.coords;
    let mut q = *angles_now;
    let mut last: Option<(f64, MassAwareShift)> = None;
    let mut step = 1.0;
    for iteration in 0..200 {
        let mut unreachable = Vec::new();
        for leg in LegId::ALL.into_iter().filter(|l| *l != lifted) {
            let a = ankles_in_platform[leg.index()] - Vector3::new(shift.x, shift.y, rise_m);
            match model.leg(leg).inverse(&a, knee_margin_rad) {
                Ok(sol) => {
                    q[leg.index()] = sol.angles;
                    if let Some(e) = abduction_within(model, leg, &sol.angles, abduction_margin_rad)
                    {
                        unreachable.push((leg, e));
                    }
                }
                // A hair past the knee margin still holds: the leg stretched as far as it goes.
                Err(e) if within_reach_tolerance(&e) => {
                    if let Some(sol) = model.leg(leg).inverse_or_nearest(&a, knee_margin_rad) {
                        q[leg.index()] = sol.angles;
                    }
                }
                Err(e) => {
                    // For the CoG, the leg stretched as far towards the contact as it goes
                    // (keeps the iteration continuous); the plan is refused by the caller.
                    if let Some(sol) = model.leg(leg).inverse_or_nearest(&a, knee_margin_rad) {
                        q[leg.index()] = sol.angles;
                    }
                    unreachable.push((leg, e));
                }
            }
        }
        let (cog, _) = model.centre_of_gravity(&q);
        let error = target_cop.coords - (shift + cog.xy().coords);
        let result = MassAwareShift {
            shift_m: shift,
            rise_m,
            angles: q,
            cog_in_platform_m: cog,
            unreachable,
        };
        // Near a straightened knee IK resolves angles to ~1e-8 rad: accept a 1e-7 m CoG error
        // once the iteration stops improving.
        if error.norm() < 1e-10 || (iteration > 20 && error.norm() < 1e-7) {
            return Ok(result);
        }
        // Near a straightened knee the map is steep: halve the step when the error grows.
        if last.as_ref().is_some_and(|(e, _)| error.norm() > *e) {
            step = (step * 0.5_f64).max(1e-3);
        }
        last = Some((error.norm(), result));
        shift += error * step;
    }
    Err(SupportError::Shift(format!(
        "the CoG iteration did not converge (CoG {:.2e} m from the CoP)",
        last.map_or(f64::NAN, |l| l.0)
    )))
}

/// How far from its singularity a support leg's knee, and from its limits its abduction, must
/// end after the chassis shift, rad.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Margins {
    pub knee_rad: f64,
    pub abduction_rad: f64,
}

/// The abduction θ1 of `leg` at `angles` as a [`hwlv_model::IkError::JointLimit`] of the limits
/// narrowed by `margin_rad`, if it lies outside them.
fn abduction_within(
    model: &RobotModel,
    leg: LegId,
    angles: &JointAngles,
    margin_rad: f64,
) -> Option<hwlv_model::IkError> {
    let lim = model.leg(leg).limits[0];
    let q = angles[0];
    (margin_rad > 0.0 && lim.into_margin(q, margin_rad) > 0.0).then(|| {
        hwlv_model::IkError::JointLimit {
            leg,
            joint: 1,
            angle_deg: q.to_degrees(),
            min_deg: (lim.min_rad + margin_rad).to_degrees(),
            max_deg: (lim.max_rad - margin_rad).to_degrees(),
        }
    })
}

/// The result of [`mass_aware_shift`].
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MassAwareShift {
    /// Chassis displacement in the ground plane.
    pub shift_m: Vector2<f64>,
    /// How far the chassis rises with the shift, on the three support legs (0 unless a support
    /// leg would end within `planner.abduction_margin_deg` of its abduction limits).
    pub rise_m: f64,
    /// Joint angles of all legs after the shift.
    pub angles: [JointAngles; 4],
    /// The CoG in the shifted {P}.
    pub cog_in_platform_m: Point3<f64>,
    /// Support legs that cannot reach their contact after the shift, and why.
    pub unreachable: Vec<(LegId, hwlv_model::IkError)>,
}

/// Everything `hwlv plan` reports, and what the gait planner needs to lift a leg.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SupportPlan {
    pub lifted: LegId,
    pub bounds_mode: BoundsMode,
    pub x_bounds_m: [(f64, f64); 4],
    /// Contacts before: ground projections of the ankles in {P}.
    pub nominal_contacts_m: [Point2<f64>; 4],
    pub nominal_cop_m: Point2<f64>,
    pub nominal_d_pr_m: f64,
    pub nominal_mos_m: f64,
    pub optimised: Redistribution,
    /// Chassis shift that puts the whole robot's CoG over the optimised CoP.
    pub shift: MassAwareShift,
    /// The friction-cone problem of the free leg's push, in the shifted {P} with z up.
    pub push_problem: PushProblem,
    /// The largest free-leg push with the wheels locked, after the shift.
    pub push: PushLimit,
    /// `f_x,desired` to use: the configured value, capped by the safety factor times the limit.
    pub climb_force_x_n: f64,
    /// How far inside their abduction limits the support legs end after the shift: the
    /// configured `planner.abduction_margin_deg`, or 0 where no plan kept it.
    pub abduction_margin_deg: f64,
}

/// Plans the support for lifting `lifted` from the posture `angles` (level chassis).
pub fn plan_support(
    config: &Config,
    model: &RobotModel,
    lifted: LegId,
    bounds_mode: BoundsMode,
    angles: &[JointAngles; 4],
) -> Result<SupportPlan, SupportError> {
    plan_support_with(
        config,
        model,
        lifted,
        bounds_mode,
        angles,
        &[(f64::NEG_INFINITY, f64::INFINITY); 4],
    )
}

/// [`plan_support`] with limits `(min, max)` on each leg's x in {P}: a support leg whose wheel
/// is pressed against the step face must not be relocated into it, and one standing on the step
/// must not roll back off its edge. Where a limit excludes the leg's current x, it stays.
///
/// In `kinematic` mode, where a support leg would end the shift within
/// `planner.abduction_margin_deg` of its abduction limits (a leg folded high on the step
/// abducts far for a sideways shift: the CoG hold would have no room to follow the free leg),
/// the chassis rises with the shift, on the three legs, by the least (5 mm steps, up to
/// `gait.max_raise_m`) that keeps every support leg that far inside (deeper, a leg abducts
/// less for the same sideways offset) and in reach with the knee margin. Where no rise does,
/// the plan keeps no abduction margin ([`SupportPlan::abduction_margin_deg`] is 0).
pub fn plan_support_with(
    config: &Config,
    model: &RobotModel,
    lifted: LegId,
    bounds_mode: BoundsMode,
    angles: &[JointAngles; 4],
    x_limits_m: &[(f64, f64); 4],
) -> Result<SupportPlan, SupportError> {
    let plan =
        |keep: Keep| plan_keeping(config, model, lifted, bounds_mode, angles, x_limits_m, keep);
    let margin_deg = match bounds_mode {
        BoundsMode::Kinematic => config.planner.abduction_margin_deg,
        BoundsMode::Paper => 0.0,
    };
    let level = plan(Keep {
        abduction_margin_deg: 0.0,
        rise_m: 0.0,
    })?;
    let margin = margin_deg.to_radians();
    let kept = LegId::ALL
        .into_iter()
        .filter(|l| *l != lifted)
        .all(|l| abduction_within(model, l, &level.shift.angles[l.index()], margin).is_none());
    if margin_deg <= 0.0 || kept {
        return Ok(SupportPlan {
            abduction_margin_deg: margin_deg,
            ..level
        });
    }
    // The least rise that keeps the margin for the level plan's contacts and shift; the plan
    // is made again at that rise (its shift moves by the legs' small change of mass).
    const STEP_M: f64 = 0.005;
    let knee = config.planner.knee_margin_deg.to_radians();
    let ankles = std::array::from_fn(|i| model.legs[i].ankle_in_platform(&angles[i]));
    let relocated = relocate(&ankles, &level.optimised);
    let s = level.shift.shift_m;
    let keeps_at = |rise: f64| {
        LegId::ALL.into_iter().filter(|l| *l != lifted).all(|l| {
            let a = relocated[l.index()] - Vector3::new(s.x, s.y, rise);
            model
                .leg(l)
                .inverse(&a, knee)
                .is_ok_and(|sol| abduction_within(model, l, &sol.angles, margin).is_none())
        })
    };
    let steps = (config.gait.max_raise_m / STEP_M + 1e-9).floor() as u32;
    // From the least rise the level plan's shift needs, up: the plan made again at a rise
    // shifts a little differently, and may need the next.
    let first = (1..=steps).find(|k| keeps_at(*k as f64 * STEP_M));
    let risen = first.into_iter().flat_map(|k| k..=steps).find_map(|k| {
        plan(Keep {
            abduction_margin_deg: margin_deg,
            rise_m: k as f64 * STEP_M,
        })
        .ok()
    });
    Ok(risen.unwrap_or(SupportPlan {
        abduction_margin_deg: 0.0,
        ..level
    }))
}

/// Whether [`plan_support_with`] succeeds, without the search for a rise: it succeeds exactly
/// when the level plan does (where no rise keeps the abduction margin it falls back to that),
/// at a quarter of the cost where a rise is searched for.
pub fn plan_support_feasible(
    config: &Config,
    model: &RobotModel,
    lifted: LegId,
    bounds_mode: BoundsMode,
    angles: &[JointAngles; 4],
    x_limits_m: &[(f64, f64); 4],
) -> bool {
    let level = Keep {
        abduction_margin_deg: 0.0,
        rise_m: 0.0,
    };
    plan_keeping(
        config,
        model,
        lifted,
        bounds_mode,
        angles,
        x_limits_m,
        level,
    )
    .is_ok()
}

/// What [`plan_keeping`] keeps: every support leg's abduction `abduction_margin_deg` inside
/// its limits after the shift, the chassis rising by `rise_m` with it.
#[derive(Clone, Copy, Debug)]
struct Keep {
    abduction_margin_deg: f64,
    rise_m: f64,
}

/// [`plan_support_with`] at one rise and abduction margin.
fn plan_keeping(
    config: &Config,
    model: &RobotModel,
    lifted: LegId,
    bounds_mode: BoundsMode,
    angles: &[JointAngles; 4],
    x_limits_m: &[(f64, f64); 4],
    keep: Keep,
) -> Result<SupportPlan, SupportError> {
    let Keep {
        abduction_margin_deg,
        rise_m,
    } = keep;
    let margin = config.planner.knee_margin_deg.to_radians();
    let ankles: [Point3<f64>; 4] =
        std::array::from_fn(|i| model.legs[i].ankle_in_platform(&angles[i]));
    let contacts: [Point2<f64>; 4] = ankles.map(|a| Point2::new(a.x, a.y));
    let mut bounds = x_bounds(model, bounds_mode, &ankles, margin)?;
    for ((b, (lo, hi)), a) in bounds.iter_mut().zip(x_limits_m).zip(&ankles) {
        b.1 = b.1.min(hi.max(a.x));
        b.0 = b.0.max(lo.min(a.x));
        if b.0 > b.1 {
            let x = a.x.clamp(b.1, b.0);
            *b = (x, x);
        }
    }
    let mut problem = RedistributionProblem::equal_loads(lifted, contacts, bounds);

    problem.tolerance_m = config.planner.objective_tolerance_m;

    let support: Vec<Point2<f64>> = LegId::ALL
        .into_iter()
        .filter(|l| *l != lifted)
        .map(|l| contacts[l.index()])
        .collect();
    let nominal_cop = hwlv_model::centre_of_pressure(&support, &[1.0; 3])
        .map_err(|e| SupportError::Shift(e.to_string()))?;
    let nominal_mos = hwlv_model::SupportPolygon::from_contacts(&support)
        .map_err(|e| SupportError::Shift(e.to_string()))?
        .margin_of_stability(&nominal_cop);

    // Optimise, then shift the chassis so the whole robot's CoG is over the CoP. In `kinematic`
    // mode a support leg must reach its contact both now and after the shift (the paper's Fig. 7:
    // legs run into the singularity while the chassis moves): shrink the bounds by the reach at
    // the shifted chassis and solve again until the shift settles.
    let mut optimised = optimise(&problem)?;
    // After the shift every support knee keeps the margin (`kinematic`) or just reaches (`paper`).
    let hold_margin = match bounds_mode {
        BoundsMode::Kinematic => margin,
        BoundsMode::Paper => 0.0,
    };
    let shift_for = |opt: &Redistribution| {
        mass_aware_shift(
            model,
            lifted,
            &relocate(&ankles, opt),
            angles,
            &opt.cop_m,
            Margins {
                knee_rad: hold_margin,
                abduction_rad: abduction_margin_deg.to_radians(),
            },
            rise_m,
        )
    };
    let mut shift = shift_for(&optimised)?;
    if bounds_mode == BoundsMode::Kinematic {
        // Each pass shrinks the bounds by the reach lost at the new shift; the chase converges
        // geometrically (about ×0.7 a pass at a 30° margin, one or two passes at 20°).
        for _ in 0..60 {
            if shift.unreachable.is_empty() {
                break;
            }
            let reach_bounds = shift_aware_bounds(
                model,
                &ankles,
                &problem.x_bounds_m,
                &Vector3::new(shift.shift_m.x, shift.shift_m.y, rise_m),
                margin,
                lifted,
            )?;
            if reach_bounds == problem.x_bounds_m {
                break;
            }
            problem.x_bounds_m = reach_bounds;
            optimised = optimise(&problem)?;
            shift = shift_for(&optimised)?;
        }
    }
    if let Some((leg, e)) = shift.unreachable.first() {
        let kept = if abduction_margin_deg > 0.0 {
            format!(", {abduction_margin_deg}° inside its abduction limits")
        } else {
            String::new()
        };
        return Err(SupportError::Shift(format!(
            "{leg} cannot hold its contact{kept} once the chassis has moved ({e})"
        )));
    }
    let bounds = problem.x_bounds_m;
    let relocated = relocate(&ankles, &optimised);

    // Push limit in the shifted frame: contacts on the ground plane, the free wheel at axle
    // height against the step face ahead of it.
    let ground_z = -model.wheel_radius_m;
    let s = Vector3::new(shift.shift_m.x, shift.shift_m.y, shift.rise_m);
    let support_legs: Vec<LegId> = LegId::ALL.into_iter().filter(|l| *l != lifted).collect();
    let support_points = std::array::from_fn(|k| {
        let a = relocated[support_legs[k].index()] - s;
        Point3::new(a.x, a.y, a.z + ground_z)
    });
    let free_ankle = model.leg(lifted).ankle_in_platform(&angles[lifted.index()]);
    let push_problem = PushProblem {
        support_points_m: support_points,
        free_contact_m: free_ankle + Vector3::new(model.wheel_radius_m, 0.0, 0.0),
        reaction_direction: -Vector3::x(),
        cog_m: shift.cog_in_platform_m,
        weight_n: model.total_weight_n(),
        friction: config.environment.ground_friction,
        min_normal_n: 0.0,
    };
    let push = max_push(&push_problem)?;
    let cap = config.planner.push_safety_factor * push.max_push_n;
    let climb_force_x_n = config.planner.climb_force_x_n.max(-cap);

    Ok(SupportPlan {
        lifted,
        bounds_mode,
        x_bounds_m: bounds,
        nominal_contacts_m: contacts,
        nominal_cop_m: nominal_cop,
        nominal_d_pr_m: nominal_cop.coords.norm(),
        nominal_mos_m: nominal_mos,
        optimised,
        shift,
        push_problem,
        push,
        climb_force_x_n,
        abduction_margin_deg,
    })
}

/// The support ankles after relocation: x from the optimiser, y and height unchanged.
fn relocate(ankles: &[Point3<f64>; 4], optimised: &Redistribution) -> [Point3<f64>; 4] {
    let mut out = *ankles;
    for leg in LegId::ALL {
        out[leg.index()].x = optimised.contacts_m[leg.index()].x;
    }
    out
}

/// Slack kept inside the shifted reach, metres.
const REACH_SLACK_M: f64 = 1e-5;

/// How far past its knee margin (reach or fold) a support ankle may end after the shift and
/// still hold its contact, metres: about a degree of a 20° knee margin. The chase of the
/// reach in [`plan_support_with`] does not always converge: where the optimised CoP follows a
/// bounded leg one for one, so does the shift, and every pass leaves the leg as far out as
/// before (a 0.16 m climb's rear-leg plan ended 0.03 mm beyond after 60 passes, refused).
const REACH_TOLERANCE_M: f64 = 5e-4;

/// Whether an inverse-kinematics failure is within [`REACH_TOLERANCE_M`] of the knee margin.
fn within_reach_tolerance(e: &hwlv_model::IkError) -> bool {
    match e {
        hwlv_model::IkError::BeyondReach { excess_m, .. } => *excess_m <= REACH_TOLERANCE_M,
        hwlv_model::IkError::TooClose { deficit_m, .. } => *deficit_m <= REACH_TOLERANCE_M,
        _ => false,
    }
}

/// `bounds` intersected with the x range each support leg reaches once the chassis has moved by
/// `shift` (and risen by its z; expressed in the unshifted {P}, where the contacts are). The
/// bounds only shrink, so the iteration that uses them ends.
fn shift_aware_bounds(
    model: &RobotModel,
    ankles: &[Point3<f64>; 4],
    bounds: &[(f64, f64); 4],
    shift: &Vector3<f64>,
    knee_margin_rad: f64,
    lifted: LegId,
) -> Result<[(f64, f64); 4], SupportError> {
    let mut out = *bounds;
    for leg in LegId::ALL.into_iter().filter(|l| *l != lifted) {
        let a = ankles[leg.index()];
        let shifted = Point3::new(a.x - shift.x, a.y - shift.y, a.z - shift.z);
        let (lo, hi) = model
            .leg(leg)
            .reachable_x_range(&shifted, knee_margin_rad)
            .ok_or(SupportError::NoReach {
                leg,
                margin_deg: knee_margin_rad.to_degrees(),
            })?;
        // A little slack: the shift is re-solved after the bounds change, and moves by round-off.
        let (lo, hi) = (lo + shift.x + REACH_SLACK_M, hi + shift.x - REACH_SLACK_M);
        let b = &mut out[leg.index()];
        *b = (b.0.max(lo), b.1.min(hi));
        if b.0 > b.1 {
            return Err(SupportError::NoReach {
                leg,
                margin_deg: knee_margin_rad.to_degrees(),
            });
        }
    }
    Ok(out)
}
