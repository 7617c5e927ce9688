//! The terrain: flat ground and steps, as boxes. The plant builds its colliders from this; no
//! controller ever reads it.

use hwlv_model::config::TerrainConfig;

/// Thickness of the ground slab below z = 0, m.
pub const GROUND_THICKNESS_M: f64 = 0.2;

/// One axis-aligned box standing on the ground, `x ∈ [start, start + length]`, `z ∈ [0, height]`,
/// across the whole ground width.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepBox {
    pub start_x_m: f64,
    pub length_m: f64,
    pub height_m: f64,
}

impl StepBox {
    pub fn end_x_m(&self) -> f64 {
        self.start_x_m + self.length_m
    }
}

/// Flat ground (top at z = 0) plus steps.
#[derive(Clone, Debug, PartialEq)]
pub struct Terrain {
    /// Ground extent in x and y, centred on the origin.
    pub ground_size_m: [f64; 2],
    pub steps: Vec<StepBox>,
}

impl Terrain {
    /// The terrain of the configuration.
    pub fn from_config(c: &TerrainConfig) -> Terrain {
        Terrain {
            ground_size_m: c.ground_size_m,
            steps: c
                .steps
                .iter()
                .map(|s| StepBox {
                    start_x_m: s.start_x_m,
                    length_m: s.length_m,
                    height_m: s.height_m,
                })
                .collect(),
        }
    }

    /// Flat ground only.
    pub fn flat(ground_size_m: [f64; 2]) -> Terrain {
        Terrain {
            ground_size_m,
            steps: Vec::new(),
        }
    }

    /// Flat ground with one step of `height_m` whose face is at `start_x_m`.
    pub fn with_step(
        ground_size_m: [f64; 2],
        start_x_m: f64,
        height_m: f64,
        length_m: f64,
    ) -> Terrain {
        Terrain {
            ground_size_m,
            steps: vec![StepBox {
                start_x_m,
                length_m,
                height_m,
            }],
        }
    }

    /// The configured ground with one step of `height_m` (2 m long) whose face is `distance_m`
    /// ahead of the robot's front wheels at the start (their leading edge: the nominal ankle x
    /// plus the wheel radius); flat ground when `height_m` is 0.
    pub fn step_ahead(config: &hwlv_model::Config, height_m: f64, distance_m: f64) -> Terrain {
        let model = hwlv_model::RobotModel::from_config(config);
        let front = model.nominal_ankles()[0].x + model.wheel_radius_m;
        let ground = config.terrain.ground_size_m;
        if height_m > 0.0 {
            Terrain::with_step(ground, front + distance_m, height_m, 2.0)
        } else {
            Terrain::flat(ground)
        }
    }

    /// The terrain height at `x` (the highest box covering it; 0 on the bare ground).
    pub fn height_at(&self, x_m: f64) -> f64 {
        self.steps
            .iter()
            .filter(|s| x_m >= s.start_x_m && x_m <= s.end_x_m())
            .map(|s| s.height_m)
            .fold(0.0, f64::max)
    }
}
