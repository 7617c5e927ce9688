//! Stability geometry of section V.A: the centre of pressure from normal forces (eq. 8-9), the
//! support polygon, and the margin of stability (MoS) of Papadopoulos and Rey: the least distance
//! from a point to the sides of the support polygon, negative outside it.

use nalgebra::{Point2, Vector2};

/// Why a support polygon or centre of pressure cannot be formed.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum StabilityError {
    #[error("a support polygon needs at least 3 contact points that are not on one line, got {0}")]
    Degenerate(usize),
    #[error("the normal forces sum to {0} N: no centre of pressure")]
    NoLoad(f64),
    #[error("{0} contact points but {1} normal forces")]
    LengthMismatch(usize, usize),
    #[error("a contact point or force is not finite")]
    NotFinite,
    #[error("axis {0}: must be 0 (x) or 1 (y)")]
    Axis(usize),
}

/// Eq. (9): the centre of pressure `(Σ f_zi x_i / Σ f_zi, Σ f_zi y_i / Σ f_zi)`, the point about
/// which the moments of the normal forces vanish (eq. 8).
pub fn centre_of_pressure(
    points: &[Point2<f64>],
    normal_forces_n: &[f64],
) -> Result<Point2<f64>, StabilityError> {
    if points.len() != normal_forces_n.len() {
        return Err(StabilityError::LengthMismatch(
            points.len(),
            normal_forces_n.len(),
        ));
    }
    if points
        .iter()
        .any(|p| !p.coords.iter().all(|c| c.is_finite()))
        || normal_forces_n.iter().any(|f| !f.is_finite())
    {
        return Err(StabilityError::NotFinite);
    }
    let total: f64 = normal_forces_n.iter().sum();
    if total <= 1e-9 {
        return Err(StabilityError::NoLoad(total));
    }
    let moment = points
        .iter()
        .zip(normal_forces_n)
        .fold(Vector2::zeros(), |acc, (p, f)| acc + p.coords * *f);
    Ok(Point2::from(moment / total))
}

/// A convex support polygon, vertices counter-clockwise.
#[derive(Clone, Debug, PartialEq)]
pub struct SupportPolygon {
    vertices: Vec<Point2<f64>>,
}

impl SupportPolygon {
    /// The convex hull of the contact points (Andrew's monotone chain); collinear points dropped.
    pub fn from_contacts(points: &[Point2<f64>]) -> Result<SupportPolygon, StabilityError> {
        if points
            .iter()
            .any(|p| !p.coords.iter().all(|c| c.is_finite()))
        {
            return Err(StabilityError::NotFinite);
        }
        let mut pts: Vec<Point2<f64>> = points.to_vec();
        pts.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
        pts.dedup_by(|a, b| (*a - *b).norm() < 1e-12);
        if pts.len() < 3 {
            return Err(StabilityError::Degenerate(points.len()));
        }
        let cross = |o: &Point2<f64>, a: &Point2<f64>, b: &Point2<f64>| (a - o).perp(&(b - o));
        let mut hull: Vec<Point2<f64>> = Vec::with_capacity(pts.len() + 1);
        // Lower chain, then upper chain; the upper one never pops into the lower one.
        for p in &pts {
            while hull.len() >= 2 && cross(&hull[hull.len() - 2], &hull[hull.len() - 1], p) <= 1e-15
            {
                hull.pop();
            }
            hull.push(*p);
        }
        let lower_len = hull.len() + 1;
        for p in pts.iter().rev().skip(1) {
            while hull.len() >= lower_len
                && cross(&hull[hull.len() - 2], &hull[hull.len() - 1], p) <= 1e-15
            {
                hull.pop();
            }
            hull.push(*p);
        }
        hull.pop();
        // The lower and upper chains meet; a hull of fewer than 3 means all points on a line.
        if hull.len() < 3 {
            return Err(StabilityError::Degenerate(points.len()));
        }
        Ok(SupportPolygon { vertices: hull })
    }

    /// Vertices, counter-clockwise.
    pub fn vertices(&self) -> &[Point2<f64>] {
        &self.vertices
    }

    /// Signed distances from `p` to each side's line (positive on the inner side): the paper's
    /// P_1..P_n. Side i runs from vertex i to vertex i+1.
    pub fn side_distances(&self, p: &Point2<f64>) -> Vec<f64> {
        let n = self.vertices.len();
        (0..n)
            .map(|i| signed_distance_to_line(&self.vertices[i], &self.vertices[(i + 1) % n], p))
            .collect()
    }

    /// Margin of stability: the least of [`Self::side_distances`]; negative when `p` is outside.
    pub fn margin_of_stability(&self, p: &Point2<f64>) -> f64 {
        self.side_distances(p)
            .into_iter()
            .fold(f64::INFINITY, f64::min)
    }

    /// The centroid of the vertices (for a triangle: the CoP of equal loads).
    pub fn vertex_centroid(&self) -> Point2<f64> {
        let sum = self
            .vertices
            .iter()
            .fold(Vector2::zeros(), |acc, v| acc + v.coords);
        Point2::from(sum / self.vertices.len() as f64)
    }
}

/// Signed distance from `p` to the line through `a` → `b`: positive on the left (the inside of a
/// counter-clockwise polygon).
pub fn signed_distance_to_line(a: &Point2<f64>, b: &Point2<f64>, p: &Point2<f64>) -> f64 {
    let e = b - a;
    e.perp(&(p - a)) / e.norm()
}

/// MoS of `p` in the polygon spanned by `contacts`: convenience for [`SupportPolygon`].
pub fn margin_of_stability(
    contacts: &[Point2<f64>],
    p: &Point2<f64>,
) -> Result<f64, StabilityError> {
    Ok(SupportPolygon::from_contacts(contacts)?.margin_of_stability(p))
}

/// Eq. (8)-(9) solved for the forces of a tripod: the normal loads of three contacts at
/// `points`, as shares of the weight (they sum to 1), that carry a weight over `cog` with no
/// horizontal forces at the contacts: the barycentric coordinates of `cog` in the triangle.
/// Negative outside it.
pub fn tripod_shares(
    points: &[Point2<f64>; 3],
    cog: &Point2<f64>,
) -> Result<[f64; 3], StabilityError> {
    if !cog.coords.iter().all(|c| c.is_finite()) {
        return Err(StabilityError::NotFinite);
    }
    let g = tripod_share_gradients(points)?;
    Ok(shares_from(&g, points, cog))
}

/// The shares at `cog` from their gradients `g`: (1, 0, 0) at `points[0]`, affine in the CoG.
fn shares_from(g: &[Vector2<f64>; 3], points: &[Point2<f64>; 3], cog: &Point2<f64>) -> [f64; 3] {
    const AT_FIRST: [f64; 3] = [1.0, 0.0, 0.0];
    let d = cog - points[0];
    std::array::from_fn(|i| AT_FIRST[i] + g[i].dot(&d))
}

/// Each share of [`tripod_shares`]' gradient in the CoG, 1/m.
fn tripod_share_gradients(points: &[Point2<f64>; 3]) -> Result<[Vector2<f64>; 3], StabilityError> {
    if points
        .iter()
        .any(|p| !p.coords.iter().all(|c| c.is_finite()))
    {
        return Err(StabilityError::NotFinite);
    }
    let (a, b, c) = (points[0], points[1], points[2]);
    let twice_area = (b - a).perp(&(c - a));
    let scale = (b - a).norm().max((c - a).norm()).max((c - b).norm());
    if twice_area.abs() <= 1e-12 * scale * scale || scale == 0.0 {
        return Err(StabilityError::Degenerate(3));
    }
    // Share i is the area of the triangle the CoG makes with the side opposite vertex i,
    // over the whole: its gradient is that side turned a quarter, over twice the area.
    let opposite = |i: usize| (points[(i + 1) % 3], points[(i + 2) % 3]);
    let g = std::array::from_fn(|i| {
        let (p, q) = opposite(i);
        let e = q - p;
        Vector2::new(-e.y, e.x) / twice_area
    });
    Ok(g)
}

/// Where along `axis` (0: x, 1: y) a tripod's CoG, its other coordinate held at `cog`'s, puts
/// the three loads nearest equal shares: the coordinate that makes the largest deviation from a
/// third, `max_i |share_i - 1/3|`, least (the nearest to `cog` among equals). Where the other
/// coordinate is the centroid's, that is the centroid's.
pub fn most_even_along(
    points: &[Point2<f64>; 3],
    cog: &Point2<f64>,
    axis: usize,
) -> Result<f64, StabilityError> {
    if axis > 1 {
        return Err(StabilityError::Axis(axis));
    }
    if !cog.coords.iter().all(|c| c.is_finite()) {
        return Err(StabilityError::NotFinite);
    }
    let g = tripod_share_gradients(points)?;
    let shares = shares_from(&g, points, cog);
    // Deviation i at cog + t along the axis: a_i + b_i t.
    let a: [f64; 3] = std::array::from_fn(|i| shares[i] - 1.0 / 3.0);
    let b: [f64; 3] = std::array::from_fn(|i| g[i][axis]);
    let worst = |t: f64| (0..3).map(|i| (a[i] + b[i] * t).abs()).fold(0.0, f64::max);
    // The least of a maximum of |affine| lies where one vanishes or two meet.
    let mut candidates = vec![0.0];
    for i in 0..3 {
        if b[i] != 0.0 {
            candidates.push(-a[i] / b[i]);
        }
        for j in 0..i {
            for sign in [1.0, -1.0] {
                let slope = b[i] - sign * b[j];
                if slope.abs() > 1e-15 {
                    candidates.push((sign * a[j] - a[i]) / slope);
                }
            }
        }
    }
    let best = candidates.into_iter().filter(|t| t.is_finite()).fold(
        (f64::INFINITY, 0.0_f64),
        |(w, bt), t| {
            let wt = worst(t);
            if wt < w - 1e-15 || ((wt - w).abs() <= 1e-15 && t.abs() < bt.abs()) {
                (wt, t)
            } else {
                (w, bt)
            }
        },
    );
    Ok(cog[axis] + best.1)
}
