//! Where the planner is in its sequence: a phase, with the step of it where a phase has several
//! motions in turn. The wire's [`Phase`] is derived from it ([`GaitState::phase`]).

use hwlv_protocol::Phase;
use serde::{Deserialize, Serialize};

/// The gait sequence's state (docs/paper.md §5), each phase with its own steps.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum GaitState {
    #[default]
    Idle,
    Driving,
    StepDetected,
    Redistributing(PlanMove),
    RelocatingSupport,
    ConfirmUnloaded(Unload),
    ShiftingChassis(Shift),
    Climbing,
    EndOfStep(OverEdge),
    Touchdown(Landing),
    Reloading(Reload),
    PostureAdjust(Posture),
    Failed(Hold),
    SafeHold,
    Done,
}

/// The support plan: made at once, or, where it failed at this height, the chassis moving up or
/// down on four wheels first and settling before it is made again.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum PlanMove {
    #[default]
    Planning,
    Moving,
    Settling,
}

/// The free leg backs off the face on the ground, then lifts clear.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum Unload {
    #[default]
    BackingOff,
    Lifting,
}

/// The chassis shift with the free leg in the air, then the free leg to its own plane while the
/// loads settle.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum Shift {
    #[default]
    Shifting,
    ToPlane,
}

/// Over the edge: the path is chosen, the free leg moves along it; or the chassis first moves up
/// or down to open it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum OverEdge {
    #[default]
    Aiming,
    Moving,
    ChassisMoving,
}

/// The free leg lowers until it touches down, then settles on the tread.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum Landing {
    #[default]
    Lowering,
    Landed,
}

/// The chassis shift undone on four wheels, then the relocated support legs rolled back.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum Reload {
    #[default]
    ShiftingBack,
    RollingBack,
}

/// After a climb: the legs roll to a common offset, the chassis re-centres over them, the legs
/// go to their depths, the four loads are evened out, and the robot drives on.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum Posture {
    #[default]
    Rolling,
    Recentring,
    Settling,
    Levelling,
    Levelled,
}

/// After a failure: a wait for the motion to stop, a free leg in the air lowered until it
/// carries, then everything held.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum Hold {
    #[default]
    Stopping,
    Lowering,
    Holding,
}

impl GaitState {
    /// The first step of `phase`.
    pub fn start(phase: Phase) -> GaitState {
        match phase {
            Phase::Idle => GaitState::Idle,
            Phase::Driving => GaitState::Driving,
            Phase::StepDetected => GaitState::StepDetected,
            Phase::Redistributing => GaitState::Redistributing(PlanMove::default()),
            Phase::RelocatingSupport => GaitState::RelocatingSupport,
            Phase::ConfirmUnloaded => GaitState::ConfirmUnloaded(Unload::default()),
            Phase::ShiftingChassis => GaitState::ShiftingChassis(Shift::default()),
            Phase::Climbing => GaitState::Climbing,
            Phase::EndOfStep => GaitState::EndOfStep(OverEdge::default()),
            Phase::Touchdown => GaitState::Touchdown(Landing::default()),
            Phase::Reloading => GaitState::Reloading(Reload::default()),
            Phase::PostureAdjust => GaitState::PostureAdjust(Posture::default()),
            Phase::Failed => GaitState::Failed(Hold::default()),
            Phase::SafeHold => GaitState::SafeHold,
            Phase::Done => GaitState::Done,
        }
    }

    /// The phase on the wire.
    pub fn phase(self) -> Phase {
        match self {
            GaitState::Idle => Phase::Idle,
            GaitState::Driving => Phase::Driving,
            GaitState::StepDetected => Phase::StepDetected,
            GaitState::Redistributing(_) => Phase::Redistributing,
            GaitState::RelocatingSupport => Phase::RelocatingSupport,
            GaitState::ConfirmUnloaded(_) => Phase::ConfirmUnloaded,
            GaitState::ShiftingChassis(_) => Phase::ShiftingChassis,
            GaitState::Climbing => Phase::Climbing,
            GaitState::EndOfStep(_) => Phase::EndOfStep,
            GaitState::Touchdown(_) => Phase::Touchdown,
            GaitState::Reloading(_) => Phase::Reloading,
            GaitState::PostureAdjust(_) => Phase::PostureAdjust,
            GaitState::Failed(_) => Phase::Failed,
            GaitState::SafeHold => Phase::SafeHold,
            GaitState::Done => Phase::Done,
        }
    }
}

macro_rules! step_of {
    ($($step:ident => $variant:ident),* $(,)?) => {
        $(impl From<$step> for GaitState {
            fn from(s: $step) -> GaitState {
                GaitState::$variant(s)
            }
        })*
    };
}

step_of!(
    PlanMove => Redistributing,
    Unload => ConfirmUnloaded,
    Shift => ShiftingChassis,
    OverEdge => EndOfStep,
    Landing => Touchdown,
    Reload => Reloading,
    Posture => PostureAdjust,
    Hold => Failed,
);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_phase_starts_at_its_first_step_and_maps_back_to_itself() {
        for phase in Phase::ALL {
            assert_eq!(GaitState::start(phase).phase(), phase);
        }
        assert_eq!(
            GaitState::start(Phase::PostureAdjust),
            Posture::Rolling.into()
        );
        assert_eq!(GaitState::from(Hold::Lowering).phase(), Phase::Failed);
    }
}
