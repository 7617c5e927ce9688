//! A small builder for the conic programs the planner solves with clarabel.
//!
//! Clarabel solves `min ½xᵀPx + qᵀx  s.t.  Ax + s = b, s ∈ K`. Here every constraint is written
//! as affine expressions `e(x)` that must lie in a cone (`e = 0`, `e ≥ 0`, or
//! `(e₀, e₁, …) ∈ SOC: e₀ ≥ ‖(e₁, …)‖`), which maps to `b = constant`, `A = −coefficients`.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};

/// `constant + Σ coefficient · x[index]`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Affine {
    pub constant: f64,
    pub terms: Vec<(usize, f64)>,
}

impl Affine {
    /// The constant `c`.
    pub fn constant(c: f64) -> Affine {
        Affine {
            constant: c,
            terms: Vec::new(),
        }
    }

    /// The variable `x[i]`.
    pub fn var(i: usize) -> Affine {
        Affine {
            constant: 0.0,
            terms: vec![(i, 1.0)],
        }
    }

    /// Adds `coefficient · x[i]`.
    pub fn plus(mut self, i: usize, coefficient: f64) -> Affine {
        if coefficient != 0.0 {
            self.terms.push((i, coefficient));
        }
        self
    }

    /// Adds a constant.
    pub fn plus_constant(mut self, c: f64) -> Affine {
        self.constant += c;
        self
    }

    /// The value at `x`.
    pub fn eval(&self, x: &[f64]) -> f64 {
        self.terms
            .iter()
            .fold(self.constant, |acc, (i, c)| acc + c * x[*i])
    }
}

/// A solver outcome that is not a solution.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ConicError {
    #[error("clarabel refused the problem: {0}")]
    Setup(String),
    #[error("clarabel stopped with status {status:?} after {iterations} iterations")]
    Status {
        status: SolverStatus,
        iterations: u32,
    },
}

impl ConicError {
    /// `true` if the solver proved (or nearly proved) that no point satisfies the constraints.
    pub fn is_infeasible(&self) -> bool {
        matches!(
            self,
            ConicError::Status {
                status: SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible,
                ..
            }
        )
    }
}

/// The solution of a conic program.
#[derive(Clone, Debug, PartialEq)]
pub struct ConicSolution {
    pub x: Vec<f64>,
    pub objective: f64,
    pub iterations: u32,
}

/// A conic program under construction.
#[derive(Clone, Debug)]
pub struct ConicProblem {
    n: usize,
    q: Vec<f64>,
    p_triplets: Vec<(usize, usize, f64)>,
    rows: Vec<Affine>,
    cones: Vec<SupportedConeT<f64>>,
}

impl ConicProblem {
    /// A problem in `n` variables with a zero objective.
    pub fn new(n: usize) -> ConicProblem {
        ConicProblem {
            n,
            q: vec![0.0; n],
            p_triplets: Vec::new(),
            rows: Vec::new(),
            cones: Vec::new(),
        }
    }

    /// Adds `coefficient · x[i]` to the objective.
    pub fn minimize_linear(&mut self, i: usize, coefficient: f64) -> &mut Self {
        self.q[i] += coefficient;
        self
    }

    /// Adds `weight · (x[i] − target)²` to the objective.
    pub fn minimize_squared_distance(&mut self, i: usize, target: f64, weight: f64) -> &mut Self {
        // ½ · 2w · x² − 2w·target · x (+ constant).
        self.p_triplets.push((i, i, 2.0 * weight));
        self.q[i] -= 2.0 * weight * target;
        self
    }

    /// `e = 0`.
    pub fn equal_zero(&mut self, e: Affine) -> &mut Self {
        self.rows.push(e);
        self.cones.push(SupportedConeT::ZeroConeT(1));
        self
    }

    /// `e ≥ 0`.
    pub fn non_negative(&mut self, e: Affine) -> &mut Self {
        self.rows.push(e);
        self.cones.push(SupportedConeT::NonnegativeConeT(1));
        self
    }

    /// `e₀ ≥ ‖(e₁, …)‖`.
    pub fn second_order(&mut self, e: Vec<Affine>) -> &mut Self {
        let k = e.len();
        self.rows.extend(e);
        self.cones.push(SupportedConeT::SecondOrderConeT(k));
        self
    }

    /// Solves with clarabel (quiet, default tolerances).
    pub fn solve(&self) -> Result<ConicSolution, ConicError> {
        let m = self.rows.len();
        let (mut ai, mut aj, mut av) = (Vec::new(), Vec::new(), Vec::new());
        let mut b = Vec::with_capacity(m);
        for (r, e) in self.rows.iter().enumerate() {
            b.push(e.constant);
            for &(j, c) in &e.terms {
                ai.push(r);
                aj.push(j);
                av.push(-c);
            }
        }
        let a = CscMatrix::new_from_triplets(m, self.n, ai, aj, av);
        let (pi, pj, pv): (Vec<_>, Vec<_>, Vec<_>) = {
            let mut pi = Vec::new();
            let mut pj = Vec::new();
            let mut pv = Vec::new();
            for &(i, j, v) in &self.p_triplets {
                // Upper triangle only.
                pi.push(i.min(j));
                pj.push(i.max(j));
                pv.push(v);
            }
            (pi, pj, pv)
        };
        let p = CscMatrix::new_from_triplets(self.n, self.n, pi, pj, pv);
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .max_iter(100)
            .build()
            .map_err(|e| ConicError::Setup(e.to_string()))?;
        let mut solver = DefaultSolver::new(&p, &self.q, &a, &b, &self.cones, settings)
            .map_err(|e| ConicError::Setup(e.to_string()))?;
        solver.solve();
        let sol = &solver.solution;
        match sol.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved
                if sol.x.iter().all(|v| v.is_finite()) =>
            {
                Ok(ConicSolution {
                    x: sol.x.clone(),
                    objective: sol.obj_val,
                    iterations: sol.iterations,
                })
            }
            status => Err(ConicError::Status {
                status,
                iterations: sol.iterations,
            }),
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn solves_a_small_socp() {
        // min t s.t. ‖(x − 3, y + 4)‖ ≤ t, x ≤ 1: optimum at x = 1, y = −4, t = 2.
        let mut p = ConicProblem::new(3);
        p.minimize_linear(2, 1.0)
            .second_order(vec![
                Affine::var(2),
                Affine::var(0).plus_constant(-3.0),
                Affine::var(1).plus_constant(4.0),
            ])
            .non_negative(Affine::constant(1.0).plus(0, -1.0));
        let s = p.solve().unwrap();
        assert!(
            (s.x[0] - 1.0).abs() < 1e-6
                && (s.x[1] + 4.0).abs() < 1e-6
                && (s.x[2] - 2.0).abs() < 1e-6,
            "{:?}",
            s.x
        );
    }

    #[test]
    fn reports_infeasibility_with_status() {
        let mut p = ConicProblem::new(1);
        p.minimize_linear(0, 1.0)
            .non_negative(Affine::var(0).plus_constant(-2.0))
            .non_negative(Affine::constant(1.0).plus(0, -1.0));
        let e = p.solve().unwrap_err();
        assert!(e.is_infeasible(), "{e}");
        assert!(e.to_string().contains("Infeasible"), "{e}");
    }

    #[test]
    fn quadratic_objective() {
        let mut p = ConicProblem::new(1);
        p.minimize_squared_distance(0, 0.7, 1.0);
        let s = p.solve().unwrap();
        assert!((s.x[0] - 0.7).abs() < 1e-7);
    }
}
