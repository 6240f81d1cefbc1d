//! The interface every controller implements, and what it reports about each step.

use glam::DVec3;
use serde::{Deserialize, Serialize};

use crate::model::{Input, State};

/// The optimisers to choose from (`fly --solver`, `bench`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum SolverKind {
    /// Model Predictive Path Integral control (sampling).
    Mppi,
    /// The gradient-based NMPC (SQP-RTI), for the tracking and contouring objectives.
    Ocp,
}

impl SolverKind {
    /// The name reports use (`Controller::solver`).
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Mppi => "mppi",
            Self::Ocp => "ocp",
        }
    }
}

/// What a controller reports about its last step, for plots, recording and metrics.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Diagnostics {
    /// Wall time of the last step, s.
    pub solve_s: f64,
    /// Lowest sampled cost of the last iteration (MPPI), or the cost at the linearisation point
    /// before the step (the OCP).
    pub min_cost: f64,
    /// Effective sample size `1 / Σ w²` of the last iteration.
    pub effective_samples: f64,
    /// How the last step's optimisation ended, for solvers that can fail (the OCP's QP status:
    /// `solved`, `max_iterations`); `None` for MPPI, which always produces an average.
    pub solver_status: Option<&'static str>,
    /// Iterations of the last step's inner solver (the OCP's interior-point iterations).
    pub solver_iterations: usize,
    /// Gate the controller is flying to.
    pub target_gate: Option<usize>,
    /// Predicted positions of the nominal trajectory after the last update.
    #[serde(skip)]
    pub predicted: Vec<DVec3>,
}

/// Why a controller could not compute an input.
#[derive(Debug, Clone, thiserror::Error)]
pub enum ControlError {
    /// The GPU backend failed and no fallback was asked for.
    #[error(transparent)]
    Gpu(#[from] crate::gpu::GpuError),
    /// The OCP's QP had no usable solution (infeasible or numerically broken); the previous
    /// input is not silently reused.
    #[error("the OCP's QP failed at t = {time_s:.3} s: {status}")]
    Solver {
        /// Simulated time of the failed step, s.
        time_s: f64,
        /// The QP's status.
        status: &'static str,
    },
}

/// A feedback controller: from the measured state to the rotor-thrust rates to apply.
pub trait Controller: Send {
    /// Computes the input to apply from `time_s` on, given the measured `state`.
    ///
    /// # Errors
    /// The controller cannot produce an input (its device failed); never a silent wrong input.
    fn step(&mut self, time_s: f64, state: &State<f64>) -> Result<Input<f64>, ControlError>;

    /// What the last step found.
    fn diagnostics(&self) -> &Diagnostics;

    /// The solver's name in reports (`mppi`, `ocp`).
    fn solver(&self) -> &'static str;

    /// The objective's name in reports.
    fn objective(&self) -> &'static str;

    /// Where the computation runs (`cpu`, `gpu`).
    fn backend(&self) -> &'static str;

    /// What it runs on, in words (the GPU adapter, or the CPU's threads).
    fn adapter(&self) -> String {
        String::new()
    }

    /// The last step's sampled trajectories on the GPU, for drawing them without a copy; `None`
    /// when they are not kept there for a renderer (the CPU backend, or a GPU backend built
    /// without one).
    fn fan(&self) -> Option<crate::gpu::FanSource<'_>> {
        None
    }

    /// The `n` lowest-cost sampled trajectories of the last step as (cost, positions), best
    /// first; empty for controllers that do not sample.
    fn sampled_paths(&mut self, _n: usize) -> Vec<(f64, Vec<DVec3>)> {
        Vec::new()
    }
}
