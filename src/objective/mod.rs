//! Objectives: what a rollout costs. The optimiser calls them through [`Objective`] and never
//! asks which one it runs; switching objective is choosing another implementation.
//!
//! Every objective's task cost is added to the shared [`Feasibility`] cost, which keeps rollouts
//! inside the model's limits and out of the ground and the gate frames.

mod contouring;
mod feasibility;
mod gate_progress;
pub mod point_mass;
mod tracking;

pub use feasibility::{Feasibility, FeasibilityParams};
pub use gate_progress::{
    GateProgress, GateProgressParams, ProgressMeasure, QNearMode, RaceEnd, TemporalRule,
};

pub use contouring::{Contouring, ContouringParams};
pub use tracking::{Tracking, TrackingParams};
#[cfg(test)]
pub(crate) use {
    contouring::ContouringBlock, feasibility::FeasibilityBlock, gate_progress::GateProgressBlock,
    tracking::TrackingBlock,
};

use std::sync::Arc;

use glam::DVec3;
use serde::{Deserialize, Serialize};

use crate::model::{Input, LANES, Lanes, State, position_of};
use crate::reference::Trajectory;
use crate::track::Track;

/// The objectives to choose from (`fly --objective`, the viewer's menu).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum ObjectiveKind {
    /// Reference-free gate progress (paper eqs. 7–8).
    Gate,
    /// Track the time-optimal reference trajectory (paper eq. 9).
    Tracking,
    /// Contouring (MPCC, paper eq. 10) along the reference's path.
    Contouring,
}

impl ObjectiveKind {
    /// Every kind, in menu order.
    pub const ALL: [Self; 3] = [Self::Gate, Self::Tracking, Self::Contouring];

    /// The name reports use (`Objective::name` of what [`build`] makes).
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Gate => "gate",
            Self::Tracking => "tracking",
            Self::Contouring => "contouring",
        }
    }

    /// Whether it follows a reference trajectory.
    #[must_use]
    pub fn needs_reference(self) -> bool {
        self != Self::Gate
    }

    /// The sampling noise σ (collective, differential; N/s) MPPI explores this objective with
    /// unless told otherwise: each objective declares its own, so the optimiser never asks which
    /// one runs. The reference-based objectives sample narrowly: their nominal starts from the
    /// reference's own inputs (the objectives' feed-forward), and wide noise only takes them off
    /// those (seeds 1–3, 3 laps: tracking RMSE 0.04–0.10 m at 0.5 / 0.25 N/s, 0.12–0.22 m at
    /// 2.5 / 0.5, 0.22–0.83 m at 20 / 3; contouring 1.004–1.036 of the reference time at 1 / 0.5,
    /// 1.025–1.081 at 20 / 3). Gate progress has no reference and finds its inputs by exploring.
    #[must_use]
    pub fn noise_sigma_n_per_s(self) -> [f32; 2] {
        match self {
            Self::Gate => [20.0, 3.0],
            Self::Tracking => [0.5, 0.25],
            Self::Contouring => [1.0, 0.5],
        }
    }
}

/// The parameters of every objective, so one switch picks which one runs.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ObjectiveParams {
    /// Gate progress.
    pub gate: GateProgressParams,
    /// Tracking.
    pub tracking: TrackingParams,
    /// Contouring.
    pub contouring: ContouringParams,
}

/// The objective `kind` for a race of `track.laps` laps of `track` (and `reference`, for the
/// reference-based ones), with `gates_passed` gates already flown (a switch during a race keeps
/// the race's progress).
///
/// # Errors
/// A reference-based objective without a reference, or contouring limits out of range.
pub fn build(
    kind: ObjectiveKind,
    params: &ObjectiveParams,
    track: &Track,
    reference: Option<Arc<Trajectory>>,
    gates_passed: usize,
) -> Result<Box<dyn Objective>, String> {
    let missing = || format!("the {} objective needs a reference trajectory", kind.name());
    Ok(match kind {
        ObjectiveKind::Gate => {
            let race_gates = track.gates.len() * track.laps as usize;
            Box::new(
                GateProgress::new(params.gate.clone(), track.frames())
                    .with_finish(race_gates)
                    .with_passed(gates_passed),
            )
        }
        ObjectiveKind::Tracking => Box::new(Tracking::new(
            params.tracking.clone(),
            reference.ok_or_else(missing)?,
        )),
        ObjectiveKind::Contouring => {
            params.contouring.validate()?;
            Box::new(Contouring::new(
                params.contouring.clone(),
                reference.ok_or_else(missing)?,
            ))
        }
    })
}

/// What an objective knows about the current control step (all its MPPI iterations).
#[derive(Clone, Copy, Debug)]
pub struct StepContext<'a> {
    /// Time of the measured state, s.
    pub time_s: f64,
    /// The measured state the rollouts start from.
    pub state: &'a State<f64>,
    /// The prediction steps.
    pub grid: StepGrid,
}

/// The prediction steps of one control step: `K` steps from `Δt`, each `growth` times the one
/// before (1: the paper's uniform steps).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepGrid {
    /// The first step, s.
    pub dt_s: f64,
    /// Ratio of each step to the one before.
    pub growth: f64,
    /// Steps `K`.
    pub horizon: usize,
}

impl StepGrid {
    /// `horizon` steps of `dt_s` each.
    #[must_use]
    pub fn uniform(dt_s: f64, horizon: usize) -> Self {
        Self {
            dt_s,
            growth: 1.0,
            horizon,
        }
    }

    /// Every step's length in `f32`, each the one before times the growth, as the WGSL
    /// rollout computes them (so both backends step alike).
    #[must_use]
    pub fn dts(&self) -> Vec<f32> {
        let growth = self.growth as f32;
        std::iter::successors(Some(self.dt_s as f32), |dt| Some(dt * growth))
            .take(self.horizon)
            .collect()
    }

    /// Whether every step is `Δt` long. Exactly: uniform steps take the paper's arithmetic,
    /// so that a race without growing steps flies bit for bit as before they existed.
    #[must_use]
    #[allow(clippy::float_cmp)]
    pub fn is_uniform(&self) -> bool {
        self.growth == 1.0
    }

    /// Time from the plan's start to the start of step `k`, s (`k = K`: the horizon's length).
    #[must_use]
    pub fn start_s(&self, k: usize) -> f64 {
        if self.is_uniform() {
            self.dt_s * k as f64
        } else {
            self.dt_s * (self.growth.powf(k as f64) - 1.0) / (self.growth - 1.0)
        }
    }

    /// Length of step `k`, s.
    #[must_use]
    pub fn dt(&self, k: usize) -> f64 {
        self.start_s(k + 1) - self.start_s(k)
    }

    /// The horizon's length, s.
    #[must_use]
    pub fn length_s(&self) -> f64 {
        self.start_s(self.horizon)
    }

    /// Where time `t_s` from the plan's start falls, in (fractional) steps: the inverse of
    /// [`StepGrid::start_s`].
    #[must_use]
    pub fn at(&self, t_s: f64) -> f64 {
        if self.is_uniform() {
            t_s / self.dt_s
        } else {
            (1.0 + t_s * (self.growth - 1.0) / self.dt_s).ln() / self.growth.ln()
        }
    }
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

/// `LANES` predicted trajectories in SIMD lanes, lane `l` of every register belonging to
/// rollout `l`: the CPU backend's form of [`Rollout`].
#[derive(Clone, Copy, Debug)]
pub struct LaneRollouts<'a> {
    /// Predicted states, `K + 1` of them.
    pub states: &'a [State<Lanes>],
    /// Inputs that acted, `K` of them.
    pub inputs: &'a [Input<Lanes>],
    /// The objective's auxiliary input at each step (`K`), or empty without one.
    pub aux: &'a [Lanes],
}

/// Rollouts packed into lanes and owned: `LANES` rollouts side by side, or one broadcast to
/// every lane (the scalar [`Objective::cost`] of an objective written in SIMD form).
#[derive(Clone, Debug)]
pub struct PackedRollouts {
    states: Vec<State<Lanes>>,
    inputs: Vec<Input<Lanes>>,
    aux: Vec<Lanes>,
}

impl PackedRollouts {
    /// Rollout `l` in lane `l` (all of the same length).
    #[must_use]
    pub fn pack(rollouts: &[Rollout<'_>; LANES]) -> Self {
        let lanes = |f: &dyn Fn(&Rollout<'_>) -> f32| {
            Lanes::from_array(std::array::from_fn(|l| f(&rollouts[l])))
        };
        let first = &rollouts[0];
        Self {
            states: (0..first.states.len())
                .map(|k| std::array::from_fn(|i| lanes(&|r| r.states[k][i])))
                .collect(),
            inputs: (0..first.inputs.len())
                .map(|k| std::array::from_fn(|i| lanes(&|r| r.inputs[k][i])))
                .collect(),
            aux: (0..first.aux.len()).map(|k| lanes(&|r| r.aux[k])).collect(),
        }
    }

    /// `rollout` in every lane.
    #[must_use]
    pub fn splat(rollout: &Rollout<'_>) -> Self {
        Self::pack(&[*rollout; LANES])
    }

    /// The packed rollouts as the CPU backend hands them to [`Objective::lane_costs`].
    #[must_use]
    pub fn view(&self) -> LaneRollouts<'_> {
        LaneRollouts {
            states: &self.states,
            inputs: &self.inputs,
            aux: &self.aux,
        }
    }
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

    /// Called once per control step, before its first MPPI iteration, with the measured state.
    fn begin_step(&mut self, ctx: &StepContext<'_>);

    /// The task cost of one rollout. Called concurrently for many rollouts.
    fn cost(&self, rollout: &Rollout<'_>) -> f64;

    /// The task costs of `LANES` rollouts at once, in the CPU backend's layout: lane `l` of
    /// the result is [`Objective::cost`] of lane `l`'s rollout, computed lane by lane (no lane
    /// may depend on another, so the costs do not depend on the lane width).
    fn lane_costs(&self, rollouts: &LaneRollouts<'_>) -> [f64; LANES];

    /// Called once per control step, after its last MPPI iteration, with the rollout of the new
    /// nominal input sequence (the gate objective keeps it for its temporal rule).
    fn end_step(&mut self, _ctx: &StepContext<'_>, _nominal: &Rollout<'_>) {}

    /// The gate the objective is currently flying to, if it has that notion.
    fn target_gate(&self) -> Option<usize> {
        None
    }

    /// The objective's WGSL twin for the GPU backend: a module implementing the objective
    /// interface described in `shaders/gate_progress.wgsl`. `None`: CPU only.
    fn wgsl(&self) -> Option<&'static str> {
        None
    }

    /// The WGSL twin's own pipeline constants (`override`s), by name: its switches between
    /// modes, so that the kernels carry no code for the modes not chosen (lavapipe executes both
    /// sides of every branch). A change recompiles the kernels at the next iteration.
    fn gpu_constants(&self) -> Vec<(&'static str, f64)> {
        Vec::new()
    }

    /// Appends this step's parameters of the WGSL twin (called after `begin_step`, before each
    /// of the step's iterations): to `block` the bytes of its parameter block, a `#[repr(C)]`
    /// Pod struct that the twin declares field for field as `ObjectiveParams` (the kernels read
    /// it as `objective_block()`; a layout test in `mppi::gpu` compares the two), and to `words` the
    /// data the twin reads with `objective_param(i)` (frames, points) from word 0.
    fn gpu_params(&self, _block: &mut Vec<u8>, _words: &mut Vec<f32>) {}

    /// The auxiliary input this objective needs sampled, if any.
    fn aux_input(&self) -> Option<AuxInput> {
        None
    }

    /// The reference trajectory the objective follows, if it uses one (drawn by the viewer).
    fn reference(&self) -> Option<&Trajectory> {
        None
    }

    /// The input the objective expects on average over `[t0_s, t1_s]` of the race (a reference's
    /// own inputs). The optimiser starts the horizon steps it has no plan for from it: every step
    /// at the first control step, the tail that each warm start adds. `None`: those steps hold
    /// the thrusts (zero rates).
    fn feedforward(&self, _t0_s: f64, _t1_s: f64) -> Option<Input<f32>> {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_switch_builds_every_objective_and_reference_ones_need_a_reference() {
        let track = Track::resolve("circle").unwrap();
        let reference = Trajectory::builtin("circle").map(Arc::new);
        let params = ObjectiveParams::default();
        for kind in ObjectiveKind::ALL {
            let built = build(kind, &params, &track, reference.clone(), 0).unwrap();
            assert_eq!(built.name(), kind.name());
            assert_eq!(built.reference().is_some(), kind.needs_reference());
            assert!(built.wgsl().is_some(), "{} has a WGSL twin", kind.name());
            let missing = build(kind, &params, &track, None, 0);
            assert_eq!(missing.is_err(), kind.needs_reference());
        }
        // A switch mid-race keeps the race's progress: the target is the next gate.
        let gate = build(ObjectiveKind::Gate, &params, &track, None, 8).unwrap();
        assert_eq!(gate.target_gate(), Some(8 % track.gates.len()));
    }
}
