//! Objectives: what a rollout costs. The optimiser calls them through [`Objective`] and never
//! asks which one it runs; switching objective is choosing another implementation.
//!
//! Every objective's task cost is added to the shared [`Feasibility`] cost, which keeps rollouts
//! inside the model's limits and out of the ground and the gate frames.

mod contouring;
mod feasibility;
mod gate_progress;
mod tracking;

pub use feasibility::{Feasibility, FeasibilityParams};
pub use gate_progress::{
    GateProgress, GateProgressParams, ProgressMeasure, QNearMode, TemporalRule,
};

pub use contouring::{Contouring, ContouringParams};
pub use tracking::{Tracking, TrackingParams};

use glam::DVec3;

use crate::model::{Input, State, position_of};
use crate::reference::Trajectory;

/// What an objective knows about the current MPPI iteration.
#[derive(Clone, Copy, Debug)]
pub struct IterationContext<'a> {
    /// Time of the measured state, s.
    pub time_s: f64,
    /// The measured state the rollouts start from.
    pub state: &'a State<f64>,
    /// Prediction step, s.
    pub dt_s: f64,
    /// Prediction steps.
    pub horizon: usize,
}

/// One predicted trajectory: `states[0..=K]` (the first is the measured state) and the
/// effective inputs `inputs[0..K]` that produced them.
#[derive(Clone, Copy, Debug)]
pub struct Rollout<'a> {
    /// Predicted states, `K + 1` of them.
    pub states: &'a [State<f32>],
    /// Inputs that acted, `K` of them.
    pub inputs: &'a [Input<f32>],
    /// The objective's auxiliary input at each step (`K` of them, inside its range), or empty
    /// when the objective has none.
    pub aux: &'a [f32],
}

/// A scalar input that MPPI samples and averages along with the rotor-thrust rates but that only
/// the objective reads: the contouring objective's progress acceleration `Δv_θ`. The optimiser
/// treats it like any input and never knows what it means.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AuxInput {
    /// Standard deviation of its sampling noise.
    pub sigma: f32,
    /// Lowest value.
    pub min: f32,
    /// Highest value.
    pub max: f32,
}

impl Rollout<'_> {
    /// Position at step `k`, in `f64` for the geometry.
    #[must_use]
    pub fn position(&self, k: usize) -> DVec3 {
        position_of(&self.states[k])
    }
}

/// A task cost over one rollout.
pub trait Objective: Send + Sync {
    /// Short name used on the command line and in reports (`gate`, `tracking`, `contouring`).
    fn name(&self) -> &'static str;

    /// Called once per iteration before any rollout is costed, with the measured state.
    fn begin_iteration(&mut self, ctx: &IterationContext<'_>);

    /// The task cost of one rollout. Called concurrently for many rollouts.
    fn cost(&self, rollout: &Rollout<'_>) -> f64;

    /// Called once per iteration with the rollout of the new nominal input sequence.
    fn end_iteration(&mut self, ctx: &IterationContext<'_>, nominal: &Rollout<'_>);

    /// The gate the objective is currently flying to, if it has that notion.
    fn target_gate(&self) -> Option<usize>;

    /// The objective's WGSL twin for the GPU backend: a module implementing the objective
    /// interface described in `shaders/gate_progress.wgsl`. `None`: CPU only.
    fn wgsl(&self) -> Option<&'static str> {
        None
    }

    /// Appends this iteration's parameters of the WGSL twin (called after `begin_iteration`).
    fn gpu_params(&self, _out: &mut Vec<f32>) {}

    /// The auxiliary input this objective needs sampled, if any.
    fn aux_input(&self) -> Option<AuxInput> {
        None
    }

    /// The reference trajectory the objective follows, if it uses one (drawn by the viewer).
    fn reference(&self) -> Option<&Trajectory> {
        None
    }
}
