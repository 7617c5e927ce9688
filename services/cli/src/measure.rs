//! Measurements: the median and tails of a set of samples.

use serde::Serialize;

/// The median and tails of a set of samples (nearest rank).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Percentiles {
    pub samples: usize,
    pub p50: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
    pub mean: f64,
}

impl Percentiles {
    /// `None` for no samples.
    pub fn of(samples: &[f64]) -> Option<Percentiles> {
        let mut v = samples.to_vec();
        v.sort_by(f64::total_cmp);
        let n = v.len();
        let max = *v.last()?;
        let q = |p: f64| v[((n as f64 - 1.0) * p).round() as usize];
        Some(Percentiles {
            samples: n,
            p50: q(0.5),
            p99: q(0.99),
            p999: q(0.999),
            max,
            mean: v.iter().sum::<f64>() / n as f64,
        })
    }
}
