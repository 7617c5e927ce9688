//! The largest push the free leg may use while climbing (section V.B, eq. 11).
//!
//! The paper asks that `f_x,desired` stay "less than the total tractive force required for keeping
//! the robot chassis static". With the three support wheels locked, each contact force lies in its
//! friction cone `‖(f_x, f_y)‖ ≤ μ f_z`; the robot is static when contact forces, the free wheel's
//! reaction and gravity balance in force and moment. The largest push magnitude `P` for which
//! such contact forces exist is one SOCP: maximise `P` over `(f_1, f_2, f_3, P)`.

use nalgebra::{Point3, Vector3};

use crate::conic::{Affine, ConicError, ConicProblem};

/// A push problem. Points in one frame with z up (gravity along −z).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PushProblem {
    /// The three support wheel-ground contact points.
    pub support_points_m: [Point3<f64>; 3],
    /// Where the free wheel touches the step face.
    pub free_contact_m: Point3<f64>,
    /// Unit direction of the step's reaction on the free wheel (−x when climbing forward).
    pub reaction_direction: Vector3<f64>,
    /// The whole robot's centre of gravity.
    pub cog_m: Point3<f64>,
    /// The whole robot's weight.
    pub weight_n: f64,
    /// Wheel-ground friction coefficient μ.
    pub friction: f64,
    /// Least normal force each support wheel must keep (0: may just unload).
    pub min_normal_n: f64,
}

/// The answer: the largest push and the support forces that hold it.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PushLimit {
    pub max_push_n: f64,
    /// Contact forces on the robot at the largest push.
    pub support_forces_n: [Vector3<f64>; 3],
}

/// Why no push limit could be found.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum PushError {
    #[error("the stance cannot hold the robot static even without a push ({0})")]
    Unstable(ConicError),
    #[error("the friction SOCP failed: {0}")]
    Solver(ConicError),
    #[error("bad input: {0}")]
    BadInput(&'static str),
}

/// Solves the friction-cone SOCP. Variables: `f_i` at `3i..3i+3`, `P` at 9.
pub fn max_push(p: &PushProblem) -> Result<PushLimit, PushError> {
    let finite = |v: &Vector3<f64>| v.iter().all(|c| c.is_finite());
    if !(p.weight_n.is_finite() && p.weight_n > 0.0) {
        return Err(PushError::BadInput("weight must be positive"));
    }
    let non_negative = |v: f64| v.is_finite() && v >= 0.0;
    if !(non_negative(p.friction) && non_negative(p.min_normal_n)) {
        return Err(PushError::BadInput(
            "friction and least normal force must be non-negative",
        ));
    }
    let dir_norm = p.reaction_direction.norm();
    if !finite(&p.reaction_direction) || dir_norm <= 1e-9 {
        return Err(PushError::BadInput(
            "reaction direction must be a non-zero vector",
        ));
    }
    let d = p.reaction_direction / dir_norm;
    if !p
        .support_points_m
        .iter()
        .chain([&p.free_contact_m, &p.cog_m])
        .all(|q| finite(&q.coords))
    {
        return Err(PushError::BadInput("points must be finite"));
    }
    const P: usize = 9;
    let mut prob = ConicProblem::new(10);
    prob.minimize_linear(P, -1.0);
    // Force balance: Σ f_i + P d − W ẑ = 0.
    for axis in 0..3 {
        let mut e = Affine::constant(if axis == 2 { -p.weight_n } else { 0.0 }).plus(P, d[axis]);
        for i in 0..3 {
            e = e.plus(3 * i + axis, 1.0);
        }
        prob.equal_zero(e);
    }
    // Moment balance about the CoG: Σ r_i × f_i + r_free × P d = 0.
    let r_free = p.free_contact_m - p.cog_m;
    let m_free = r_free.cross(&d);
    for axis in 0..3 {
        let mut e = Affine::default().plus(P, m_free[axis]);
        for i in 0..3 {
            let r = p.support_points_m[i] - p.cog_m;
            // (r × f)_axis = r_{a+1} f_{a+2} − r_{a+2} f_{a+1}.
            let (a1, a2) = ((axis + 1) % 3, (axis + 2) % 3);
            e = e.plus(3 * i + a2, r[a1]).plus(3 * i + a1, -r[a2]);
        }
        prob.equal_zero(e);
    }
    for i in 0..3 {
        prob.second_order(vec![
            Affine::default().plus(3 * i + 2, p.friction),
            Affine::var(3 * i),
            Affine::var(3 * i + 1),
        ]);
        prob.non_negative(Affine::var(3 * i + 2).plus_constant(-p.min_normal_n));
    }
    prob.non_negative(Affine::var(P));
    // Cap P: a push beyond μ·W can never be held; keeps the problem bounded for μ = 0 too.
    prob.non_negative(Affine::constant(p.friction * p.weight_n + 1.0).plus(P, -1.0));
    let s = prob.solve().map_err(|e| {
        if e.is_infeasible() {
            PushError::Unstable(e)
        } else {
            PushError::Solver(e)
        }
    })?;
    Ok(PushLimit {
        max_push_n: s.x[P].max(0.0),
        support_forces_n: std::array::from_fn(|i| {
            Vector3::new(s.x[3 * i], s.x[3 * i + 1], s.x[3 * i + 2])
        }),
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn problem(cog: Point3<f64>) -> PushProblem {
        PushProblem {
            support_points_m: [
                Point3::new(0.156, 0.155, 0.0),
                Point3::new(0.0, -0.155, 0.0),
                Point3::new(-0.156, 0.155, 0.0),
            ],
            free_contact_m: Point3::new(0.196, -0.155, 0.04),
            reaction_direction: -Vector3::x(),
            cog_m: cog,
            weight_n: 107.91,
            friction: 0.8,
            min_normal_n: 0.0,
        }
    }

    #[test]
    fn push_is_bounded_by_friction_and_balance_holds() {
        let p = problem(Point3::new(0.0, 0.0517, 0.25));
        let r = max_push(&p).unwrap();
        assert!(r.max_push_n > 3.0, "{}", r.max_push_n);
        assert!(r.max_push_n <= p.friction * p.weight_n + 1e-6);
        let total: Vector3<f64> =
            r.support_forces_n.iter().sum::<Vector3<f64>>() - Vector3::x() * r.max_push_n;
        assert!(
            (total - Vector3::new(0.0, 0.0, p.weight_n)).norm() < 1e-5,
            "{total}"
        );
        for f in r.support_forces_n {
            assert!(f.xy().norm() <= p.friction * f.z + 1e-6);
        }
    }

    #[test]
    fn more_friction_allows_more_push() {
        let mut p = problem(Point3::new(0.0, 0.0517, 0.25));
        p.friction = 0.3;
        let low = max_push(&p).unwrap().max_push_n;
        p.friction = 0.8;
        let high = max_push(&p).unwrap().max_push_n;
        assert!(high > low + 1.0, "{low} {high}");
        p.friction = 0.0;
        assert!(max_push(&p).unwrap().max_push_n < 1e-6);
    }

    #[test]
    fn cog_outside_support_is_unstable() {
        let p = problem(Point3::new(0.5, 0.0, 0.25));
        assert!(matches!(max_push(&p), Err(PushError::Unstable(_))));
    }
}
