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
