//! The force-redistribution optimiser of section V.A.
//!
//! With one leg lifted, the three support legs may slide their contacts along x (sagittal
//! rolling; y stays). The paper minimises eq. (10), `f = D_pr − min(P1, P2, P3)`, where the CoP
//! follows from the target loads by eq. (9), `D_pr` is its distance from the chassis centre and
//! `P_k` its distances to the sides of the support triangle, with x bounds per leg.
//!
//! `f` is not convex in the contact positions, but with y fixed two facts make it tractable:
//! the CoP is linear in x, and the cross product `e_k × (CoP − p_i)` of each side is linear in x
//! too, while the side length `‖e_k‖` is convex. So for a fixed margin `m ≥ 0`, the set
//! `{x : P_k(x) ≥ m ∀k} = {x : m‖e_k(x)‖ ≤ e_k × (CoP − p_i)}` is a second-order cone, and
//! `D*(m) = min {D_pr(x) : P_k(x) ≥ m}` is an SOCP. The optimiser is an outer search over SOCPs:
//!
//! 1. `m = 0` gives the least chassis travel `D0` with the CoP inside the triangle;
//! 2. the generalised Dinkelbach iteration on `max_x min_k P_k(x)` (each step an SOCP;
//!    superlinear) gives `m1`, the largest margin at `D_pr = D0`, and `m_max`, the largest
//!    margin at all; `g(m) = D*(m) − m` falls with slope −1 up to `m1`;
//! 3. `g` is minimised over `[m1, m_max]`: at `m1` when it rises right of it (the paper's
//!    cases, where `m1 = m_max`), else by golden-section search;
//! 4. the objective is flat in places (docs/paper.md §4): among the points within the tolerance of
//!    the optimum, one last SOCP picks the least leg travel `Σ (x − x_now)²`.

use nalgebra::{Point2, Vector2};

use hwlv_model::stability::SupportPolygon;
use hwlv_model::LegId;

use crate::conic::{Affine, ConicError, ConicProblem};

/// One redistribution problem: which leg lifts, where the contacts are, the x bounds.
#[derive(Clone, Debug, PartialEq)]
pub struct RedistributionProblem {
    pub lifted: LegId,
    /// Contact points (ground projection of the wheel contacts) in {P} axes, chassis centre at the
    /// origin; the lifted leg's entry is ignored.
    pub contacts_m: [Point2<f64>; 4],
    /// Target normal loads (any scale) of each leg; the lifted leg's is ignored. Equal shares are
    /// the paper's W/3.
    pub loads: [f64; 4],
    /// Bounds `[lo, hi]` on each support leg's x.
    pub x_bounds_m: [(f64, f64); 4],
    /// The point `D_pr` is measured from (the chassis centre).
    pub origin_m: Point2<f64>,
    /// Convergence tolerance on `f` and on the margin, metres.
    pub tolerance_m: f64,
}

impl RedistributionProblem {
    /// Equal loads on the three support legs, chassis centre at the origin.
    pub fn equal_loads(
        lifted: LegId,
        contacts_m: [Point2<f64>; 4],
        x_bounds_m: [(f64, f64); 4],
    ) -> Self {
        RedistributionProblem {
            lifted,
            contacts_m,
            loads: [1.0; 4],
            x_bounds_m,
            origin_m: Point2::origin(),
            tolerance_m: 1e-7,
        }
    }
}

/// The optimised support.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Redistribution {
    /// All four contacts; the support legs' x optimised, the lifted leg's unchanged.
    pub contacts_m: [Point2<f64>; 4],
    /// The target CoP, eq. (9).
    pub cop_m: Point2<f64>,
    /// Distance from the origin (chassis centre) to the CoP.
    pub d_pr_m: f64,
    /// Margin of stability of the CoP in the support triangle.
    pub mos_m: f64,
    /// Eq. (10) at the optimum.
    pub objective_m: f64,
    /// How far each leg's contact moves along x (0 for the lifted leg).
    pub dx_m: [f64; 4],
    /// SOCPs solved.
    pub socp_count: u32,
}

/// Why no redistribution was found.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum RedistributionError {
    #[error("no support positions within the bounds put the CoP inside the support triangle of {0:?} ({1})")]
    NoStableSupport([LegId; 3], ConicError),
    #[error("the optimiser failed while {stage}: {error}")]
    Solver {
        stage: &'static str,
        error: ConicError,
    },
    #[error("bad input: {0}")]
    BadInput(String),
}

/// The support triangle of a problem: legs in counter-clockwise order and the linear forms.
struct Triangle {
    legs: [LegId; 3],
    y: [f64; 3],
    /// Normalised load weights of the three legs (sum 1).
    w: [f64; 3],
    /// CoP y: constant, since y does not move.
    cop_y: f64,
    /// For side k (from vertex k to k+1): coefficients of `e_k × (CoP − p_k)` in x.
    cross: [[f64; 3]; 3],
    lo: [f64; 3],
    hi: [f64; 3],
    origin: Point2<f64>,
    /// The support legs' x now (the start of the least-travel term).
    x_now: [f64; 3],
    /// SOCPs solved so far.
    socps: std::cell::Cell<u32>,
}

impl Triangle {
    fn new(p: &RedistributionProblem) -> Result<Triangle, RedistributionError> {
        let support: Vec<LegId> = LegId::ALL.into_iter().filter(|l| *l != p.lifted).collect();
        let mut legs = [support[0], support[1], support[2]];
        for l in legs {
            let (lo, hi) = p.x_bounds_m[l.index()];
            let c = p.contacts_m[l.index()];
            if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                return Err(RedistributionError::BadInput(format!(
                    "{l}: x bounds [{lo}, {hi}] are not an interval"
                )));
            }
            if !(c.x.is_finite() && c.y.is_finite()) {
                return Err(RedistributionError::BadInput(format!(
                    "{l}: contact {c} is not finite"
                )));
            }
            if !(p.loads[l.index()].is_finite() && p.loads[l.index()] > 0.0) {
                return Err(RedistributionError::BadInput(format!(
                    "{l}: target load must be positive"
                )));
            }
        }
        // Orient counter-clockwise as the contacts stand now.
        let pt = |l: LegId| p.contacts_m[l.index()];
        let area2 = (pt(legs[1]) - pt(legs[0])).perp(&(pt(legs[2]) - pt(legs[0])));
        if area2.abs() < 1e-12 {
            return Err(RedistributionError::BadInput(
                "the support contacts lie on one line".into(),
            ));
        }
        if area2 < 0.0 {
            legs.swap(1, 2);
        }
        let y = legs.map(|l| pt(l).y);
        let total: f64 = legs.iter().map(|l| p.loads[l.index()]).sum();
        let w = legs.map(|l| p.loads[l.index()] / total);
        let cop_y = (0..3).map(|k| w[k] * y[k]).sum::<f64>();
        // e_k × (c − p_i) = (x_j − x_i)(c_y − y_i) − (y_j − y_i)(c_x − x_i), c_x = Σ w x.
        let mut cross = [[0.0; 3]; 3];
        for (k, row) in cross.iter_mut().enumerate() {
            let (i, j) = (k, (k + 1) % 3);
            let a = cop_y - y[i];
            let dy = y[j] - y[i];
            row[j] += a;
            row[i] += -a + dy;
            for (m, wm) in w.iter().enumerate() {
                row[m] -= dy * wm;
            }
        }
        Ok(Triangle {
            legs,
            y,
            w,
            cop_y,
            cross,
            lo: legs.map(|l| p.x_bounds_m[l.index()].0),
            hi: legs.map(|l| p.x_bounds_m[l.index()].1),
            origin: p.origin_m,
            x_now: legs.map(|l| pt(l).x),
            socps: std::cell::Cell::new(0),
        })
    }

    fn cop(&self, x: &[f64]) -> Point2<f64> {
        Point2::new((0..3).map(|k| self.w[k] * x[k]).sum(), self.cop_y)
    }

    fn d_pr(&self, x: &[f64]) -> f64 {
        (self.cop(x) - self.origin).norm()
    }

    fn side(&self, k: usize, x: &[f64]) -> Vector2<f64> {
        let j = (k + 1) % 3;
        Vector2::new(x[j] - x[k], self.y[j] - self.y[k])
    }

    fn cross_form(&self, k: usize) -> Affine {
        (0..3).fold(Affine::default(), |e, m| e.plus(m, self.cross[k][m]))
    }

    /// The true side distances P_k (signed, positive inside) for this orientation.
    fn margins(&self, x: &[f64]) -> [f64; 3] {
        std::array::from_fn(|k| self.cross_form(k).eval(x) / self.side(k, x).norm())
    }

    fn mos(&self, x: &[f64]) -> f64 {
        self.margins(x).into_iter().fold(f64::INFINITY, f64::min)
    }

    fn objective(&self, x: &[f64]) -> f64 {
        self.d_pr(x) - self.mos(x)
    }

    fn add_bounds(&self, p: &mut ConicProblem) {
        for k in 0..3 {
            p.non_negative(Affine::var(k).plus_constant(-self.lo[k]));
            p.non_negative(Affine::constant(self.hi[k]).plus(k, -1.0));
        }
    }

    /// `P_k(x) ≥ m` for every side: `(e_k × (c − p_k), m·e_k) ∈ SOC`.
    fn add_margin(&self, p: &mut ConicProblem, m: f64) {
        for k in 0..3 {
            let j = (k + 1) % 3;
            if m == 0.0 {
                p.non_negative(self.cross_form(k));
            } else {
                p.second_order(vec![
                    self.cross_form(k),
                    Affine::default().plus(j, m).plus(k, -m),
                    Affine::constant(m * (self.y[j] - self.y[k])),
                ]);
            }
        }
    }

    /// `‖CoP(x) − origin‖ ≤ t`, with `t` the variable `t_index` or a constant bound.
    fn add_distance(&self, p: &mut ConicProblem, t: Affine) {
        let cx = (0..3).fold(Affine::constant(-self.origin.x), |e, k| {
            e.plus(k, self.w[k])
        });
        p.second_order(vec![t, cx, Affine::constant(self.cop_y - self.origin.y)]);
    }

    /// SOCP: `D*(m) = min D_pr(x) s.t. P_k(x) ≥ m`. Variables x0, x1, x2, t.
    fn min_distance_at_margin(&self, m: f64) -> Result<[f64; 3], ConicError> {
        let mut p = ConicProblem::new(4);
        p.minimize_linear(3, 1.0);
        self.add_distance(&mut p, Affine::var(3));
        self.add_margin(&mut p, m);
        self.add_bounds(&mut p);
        self.socps.set(self.socps.get() + 1);
        let s = p.solve()?;
        Ok([s.x[0], s.x[1], s.x[2]])
    }

    /// One generalised Dinkelbach step for `max_x min_k N_k(x)/‖e_k(x)‖`: maximise `s` with
    /// `N_k(x) − λ‖e_k(x)‖ ≥ s·‖e_k(x_n)‖`, optionally with `D_pr ≤ d_max`. Variables x0, x1,
    /// x2, s.
    fn dinkelbach_step(
        &self,
        lambda: f64,
        x_n: &[f64; 3],
        d_max: Option<f64>,
    ) -> Result<([f64; 3], f64), ConicError> {
        let mut p = ConicProblem::new(4);
        if let Some(d) = d_max {
            self.add_distance(&mut p, Affine::constant(d));
        }
        p.minimize_linear(3, -1.0);
        for k in 0..3 {
            let j = (k + 1) % 3;
            let len_n = self.side(k, x_n).norm();
            p.second_order(vec![
                self.cross_form(k).plus(3, -len_n),
                Affine::default().plus(j, lambda).plus(k, -lambda),
                Affine::constant(lambda * (self.y[j] - self.y[k])),
            ]);
        }
        self.add_bounds(&mut p);
        // Keep s bounded when λ is far below the optimum.
        p.non_negative(Affine::constant(1.0).plus(3, -1.0));
        self.socps.set(self.socps.get() + 1);
        let s = p.solve()?;
        Ok(([s.x[0], s.x[1], s.x[2]], s.x[3]))
    }

    /// SOCP: least travel `Σ (x − x_now)²` with `D_pr ≤ d_max` and `P_k ≥ m`.
    fn least_travel(&self, d_max: f64, m: f64) -> Result<[f64; 3], ConicError> {
        let mut p = ConicProblem::new(3);
        for k in 0..3 {
            p.minimize_squared_distance(k, self.x_now[k], 1.0);
        }
        self.add_distance(&mut p, Affine::constant(d_max));
        self.add_margin(&mut p, m.max(0.0));
        self.add_bounds(&mut p);
        self.socps.set(self.socps.get() + 1);
        let s = p.solve()?;
        Ok([s.x[0], s.x[1], s.x[2]])
    }
}

impl Triangle {
    /// The largest margin `max_x MoS(x)` (optionally with `D_pr ≤ d_max`) by the generalised
    /// Dinkelbach iteration from a feasible `x_start`. Returns the margin and its point.
    fn largest_margin(&self, x_start: [f64; 3], d_max: Option<f64>, tol: f64) -> (f64, [f64; 3]) {
        let mut lambda = self.mos(&x_start).max(0.0);
        let mut x_n = x_start;
        for _ in 0..30 {
            let (x, s) = match self.dinkelbach_step(lambda, &x_n, d_max) {
                Ok(v) => v,
                // At λ = max the feasible set may shrink to a point; the last iterate stands.
                Err(_) => break,
            };
            let next = self.mos(&x);
            let feasible = d_max.is_none_or(|d| self.d_pr(&x) <= d + tol);
            if next > lambda && feasible {
                lambda = next;
                x_n = x;
            }
            if s <= tol {
                break;
            }
        }
        (lambda, x_n)
    }
}

/// Solves the redistribution problem (eq. 9-10) as described in the module docs.
pub fn optimise(problem: &RedistributionProblem) -> Result<Redistribution, RedistributionError> {
    let tri = Triangle::new(problem)?;
    let tol = problem.tolerance_m.max(1e-10);
    let solve = |stage: &'static str, r: Result<[f64; 3], ConicError>| {
        r.map_err(|error| RedistributionError::Solver { stage, error })
    };
    let mut best: [f64; 3];
    let consider = |best: &mut [f64; 3], x: [f64; 3]| {
        if tri.objective(&x) < tri.objective(best) {
            *best = x;
        }
    };

    // 1. The least chassis travel D0 with the CoP inside the triangle.
    let x0 = tri
        .min_distance_at_margin(0.0)
        .map_err(|e| RedistributionError::NoStableSupport(tri.legs, e))?;
    let d0 = tri.d_pr(&x0);
    best = x0;

    // 2. D*(m) stays at D0 up to m1, the largest margin with D_pr ≤ D0; g(m) = D0 − m falls
    //    until there. The largest margin overall is m_max.
    let (m1, x1) = tri.largest_margin(x0, Some(d0 + tol), tol);
    consider(&mut best, x1);
    let (m_max, x_max) = tri.largest_margin(x1, None, tol);
    consider(&mut best, x_max);

    // 3. On [m1, m_max], g(m) = D*(m) − m is convex: its minimum is at m1 unless g still falls
    //    just right of m1; then golden-section search.
    if m_max > m1 + 2.0 * tol {
        let g = |m: f64| -> Result<(f64, [f64; 3]), RedistributionError> {
            let x = solve("minimising D_pr at a margin", tri.min_distance_at_margin(m))?;
            Ok((tri.d_pr(&x) - m, x))
        };
        let m_right = m_max - tol;
        // The slope of g just right of m1, by a short finite difference (the SOCPs resolve D_pr
        // to ~1e-9 m, far below the step's effect).
        let h = (10.0 * tol).max(1e-6).min(0.5 * (m_right - m1));
        let (g_m1, x_m1) = g(m1)?;
        let (g_probe, x_probe) = g(m1 + h)?;
        consider(&mut best, x_m1);
        consider(&mut best, x_probe);
        if g_probe < g_m1 - 1e-10 {
            let phi = 0.5 * (5f64.sqrt() - 1.0);
            let (mut a, mut b) = (m1, m_right);
            let mut c = b - phi * (b - a);
            let mut d = a + phi * (b - a);
            let (mut gc, xc) = g(c)?;
            let (mut gd, xd) = g(d)?;
            consider(&mut best, xc);
            consider(&mut best, xd);
            while b - a > tol {
                if gc < gd {
                    (b, d, gd) = (d, c, gc);
                    c = b - phi * (b - a);
                    let (gv, x) = g(c)?;
                    gc = gv;
                    consider(&mut best, x);
                } else {
                    (a, c, gc) = (c, d, gd);
                    d = a + phi * (b - a);
                    let (gv, x) = g(d)?;
                    gd = gv;
                    consider(&mut best, x);
                }
            }
        }
    }

    // 4. Least leg travel among the (near-)optimal points.
    let (d_best, m_best) = (tri.d_pr(&best), tri.mos(&best));
    if let Ok(x) = tri.least_travel(d_best + tol, m_best - tol) {
        // Both constraints may be active: the objective can be up to 2·tol worse.
        if tri.objective(&x) <= tri.objective(&best) + 3.0 * tol {
            best = x;
        }
    }
    // Clamp round-off outside the bounds.
    for (k, x) in best.iter_mut().enumerate() {
        *x = x.clamp(tri.lo[k], tri.hi[k]);
    }

    let mut contacts = problem.contacts_m;
    let mut dx = [0.0; 4];
    for (k, leg) in tri.legs.iter().enumerate() {
        dx[leg.index()] = best[k] - contacts[leg.index()].x;
        contacts[leg.index()].x = best[k];
    }
    let support: Vec<Point2<f64>> = tri.legs.iter().map(|l| contacts[l.index()]).collect();
    let cop = tri.cop(&best);
    let mos = SupportPolygon::from_contacts(&support)
        .map(|poly| poly.margin_of_stability(&cop))
        .map_err(|e| RedistributionError::BadInput(e.to_string()))?;
    Ok(Redistribution {
        contacts_m: contacts,
        cop_m: cop,
        d_pr_m: tri.d_pr(&best),
        mos_m: mos,
        objective_m: tri.d_pr(&best) - mos,
        dx_m: dx,
        socp_count: tri.socps.get(),
    })
}

/// Eq. (10) for any support x by direct evaluation (no solver): for tests and brute force.
/// Returns `None` when the CoP is outside the triangle or the triangle is degenerate.
pub fn objective_at(
    problem: &RedistributionProblem,
    support_x: &[f64; 3],
) -> Option<(f64, f64, f64)> {
    let tri = Triangle::new(problem).ok()?;
    // support_x is in LegId order of the support legs; map into the triangle's order.
    let support: Vec<LegId> = LegId::ALL
        .into_iter()
        .filter(|l| *l != problem.lifted)
        .collect();
    let mut x = [0.0; 3];
    for (k, leg) in tri.legs.iter().enumerate() {
        let pos = support.iter().position(|l| l == leg)?;
        x[k] = support_x[pos];
    }
    let mos = tri.mos(&x);
    if mos.is_nan() || mos < 0.0 {
        return None;
    }
    Some((tri.objective(&x), tri.d_pr(&x), mos))
}
