//! The gait planner's core: the support optimiser of section V.A and the push limit of V.B.
//!
//! Pure functions of the robot model and the measured posture; no I/O, no clock.

pub mod friction;
pub mod gait;
pub mod guard;
pub mod redistribution;
pub mod support;

pub use friction::{max_push, PushError, PushLimit, PushProblem};
pub use gait::{GaitPlanner, PhaseEvent};
pub use redistribution::{optimise, Redistribution, RedistributionError, RedistributionProblem};
pub use support::{
    mass_aware_shift, plan_support, plan_support_feasible, plan_support_with, x_bounds, Margins,
    MassAwareShift, SupportError, SupportPlan,
};
