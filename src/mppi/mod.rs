//! Model Predictive Path Integral control (paper eqs. 3–5, Algorithm 1).
//!
//! Each iteration draws `M` input sequences around the warm-started nominal, rolls them out with
//! the shared RK4 model, costs them with the objective plus the feasibility terms, and replaces
//! the nominal by the softmax-weighted average of the inputs that acted. [`Mppi`] owns the
//! iteration (warm start, objective bookkeeping, the nominal's rollout) and hands the sampling,
//! rollouts, costs and update to a [`Backend`]: [`CpuBackend`] (SIMD lanes and rayon) or
//! [`GpuBackend`] (WGSL compute kernels). Noise is a pure function of (seed, iteration, sample,
//! step) on both, so a run is reproducible whatever the thread count, and the two backends draw
//! the same samples.

mod cpu;
mod gpu;
mod noise;
mod params;

pub use cpu::CpuBackend;
pub use gpu::{GpuBackend, SampledPaths};
pub use noise::normals;
pub use params::{DT_GROWTH_RULE, DT_RULE, MAX_DT_S, MppiParams, NoiseSigma, ParamError};

use std::time::Instant;

use glam::DVec3;

use crate::controller::{ControlError, Controller, Diagnostics};
use crate::gpu::{FanSource, GpuContext, GpuError};
use crate::model::{
    Constants, INPUT_DIM, Input, QuadParams, STATE_DIM, State, V, position_of, rk4_step,
};
use crate::objective::{
    AuxInput, Feasibility, FeasibilityParams, Objective, Rollout, StepContext, StepGrid,
};
use crate::track::Track;

/// Rotor signs of the roll, pitch and yaw noise directions (the torque map of paper eq. 2), so
/// noise drawn in the collective/roll/pitch/yaw basis becomes rotor-thrust rates.
const MIX: [[f32; 4]; 3] = [
    [1.0, 1.0, -1.0, -1.0],
    [-1.0, 1.0, 1.0, -1.0],
    [1.0, -1.0, 1.0, -1.0],
];

/// What a backend needs for one iteration.
pub struct Job<'a> {
    /// The measured state the rollouts start from.
    pub x0: &'a State<f32>,
    /// Iteration counter (a noise key).
    pub iteration: u32,
    /// The optimiser's parameters.
    pub params: &'a MppiParams,
    /// The task cost, already prepared for this iteration.
    pub objective: &'a dyn Objective,
    /// The feasibility costs, already prepared for this iteration.
    pub feasibility: &'a Feasibility,
    /// The objective's auxiliary input, sampled and averaged like the rotor inputs.
    pub aux: Option<AuxInput>,
    /// Factor on σ for this iteration: `sigma_decay` to the power of the iteration's index
    /// within its control step.
    pub sigma_scale: f32,
    /// The prediction steps of this control step.
    pub grid: StepGrid,
}

impl Job<'_> {
    /// This iteration's noise σ (collective, roll, pitch, yaw), annealed by its index.
    #[must_use]
    pub fn sigma(&self) -> [f32; 4] {
        self.params.sigma.as_array().map(|s| s * self.sigma_scale)
    }
}

/// Noise key of the auxiliary input: its normals come from the same hash with the iteration
/// counter's top bit flipped, so they never coincide with the rotor noise.
pub const AUX_NOISE_KEY: u32 = 0x8000_0000;

/// Samples costing more than the best by this many λ weigh less than `e^-30 ≈ 1e-13` of its
/// weight: nothing in an `f32` sum, even of 32768 such terms. Both backends give them weight
/// zero and leave their inputs out of the weighted sums, so those read only the few samples
/// that matter (the GPU's kernels get it as the pipeline constant `WEIGHT_CUTOFF`).
pub const WEIGHT_CUTOFF: f64 = 30.0;

/// Diagnostics of one iteration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stats {
    /// Lowest sampled cost.
    pub min_cost: f64,
    /// Effective sample size `(Σw)² / Σw²`.
    pub effective_samples: f64,
    /// The iteration's kernels as the device timed them, when timing is on.
    pub kernels: Option<KernelTimes>,
}

/// Device time of each kernel of one GPU iteration, ms (from timestamp queries).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct KernelTimes {
    /// Sampling, rollouts and costs.
    pub rollout: f64,
    /// The minimum cost.
    pub minimum: f64,
    /// Weighted sums over chunks of samples.
    pub partial_sums: f64,
    /// The new nominal and the diagnostics.
    pub final_average: f64,
}

/// Every sample of the last iteration, for recording and tests.
#[derive(Clone, Debug, Default)]
pub struct Samples {
    /// Total cost of each sample (sample 0 is the nominal).
    pub costs: Vec<f64>,
    /// Inputs that acted, sample-major: `M × K`.
    pub inputs: Vec<Input<f32>>,
}

/// Where an iteration's samples are drawn, rolled out, costed and averaged.
pub trait Backend: Send {
    /// `cpu` or `gpu`, as reports name it.
    fn name(&self) -> &'static str;

    /// What it runs on, in words.
    fn adapter(&self) -> String;

    /// One iteration around `nominal` (and the auxiliary input's nominal `aux`, `K` values when
    /// `job.aux` is set), which are replaced by their weighted averages (and left unchanged when
    /// the iteration fails).
    ///
    /// # Errors
    /// A GPU fault; the CPU backend does not fail.
    fn iterate(
        &mut self,
        job: &Job<'_>,
        nominal: &mut [Input<f32>],
        aux: &mut [f32],
    ) -> Result<Stats, GpuError>;

    /// Prepares for `params` (new M or K) before the next iteration; the CPU backend sizes its
    /// buffers per iteration and needs nothing.
    ///
    /// # Errors
    /// The GPU cannot hold the new size.
    fn resize(&mut self, _params: &MppiParams) -> Result<(), GpuError> {
        Ok(())
    }

    /// The last iteration's sampled trajectories where they live on the GPU, for drawing the
    /// fan without a copy, coloured by their weights at temperature `lambda`; `None` on the CPU
    /// and on a GPU backend built without a renderer ([`SampledPaths::Private`]).
    fn fan(&self, _lambda: f32) -> Option<FanSource<'_>> {
        None
    }

    /// The costs and acted inputs of the last iteration's first `samples` samples.
    ///
    /// # Errors
    /// A GPU fault.
    fn samples(&mut self, samples: usize, horizon: usize) -> Result<Samples, GpuError>;

    /// Times each kernel of the following iterations on the device (`on`) or stops; returns
    /// whether the backend can (a GPU whose adapter has timestamp queries).
    fn time_kernels(&mut self, _on: bool) -> bool {
        false
    }
}

/// Why [`Mppi::set_params`] refused new parameters.
#[derive(Debug, Clone, thiserror::Error)]
pub enum RetuneError {
    /// A parameter out of range.
    #[error(transparent)]
    Param(#[from] ParamError),
    /// The GPU backend cannot be resized.
    #[error(transparent)]
    Gpu(#[from] GpuError),
}

/// Which backend runs the samples.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum,
)]
pub enum BackendChoice {
    /// The GPU when a hardware adapter exists, otherwise the CPU (with a one-line notice); a GPU
    /// that fails during a run hands over to the CPU.
    Auto,
    /// SIMD lanes and rayon on the CPU.
    Cpu,
    /// WGSL compute kernels on any compute-capable adapter, software ones (lavapipe) included.
    Gpu,
}

/// The backend `choice` asks for, and a notice for the user when `auto` settled for the CPU.
///
/// # Errors
/// With `gpu`: no adapter, or the kernels failed to build.
pub fn make_backend(
    choice: BackendChoice,
    quad: &QuadParams,
    params: &MppiParams,
    objective: &dyn Objective,
) -> Result<(Box<dyn Backend>, Option<String>), GpuError> {
    let gpu = || -> Result<GpuBackend, GpuError> {
        let ctx = GpuContext::new()?;
        if choice == BackendChoice::Auto && ctx.is_software() {
            return Err(GpuError::NoAdapter(format!(
                " in hardware (only the software adapter {})",
                ctx.adapter_name()
            )));
        }
        GpuBackend::new(ctx, quad, params, objective, SampledPaths::Private)
    };
    match choice {
        BackendChoice::Cpu => Ok((Box::new(CpuBackend::new(quad)), None)),
        BackendChoice::Gpu => Ok((Box::new(gpu()?), None)),
        BackendChoice::Auto => match gpu() {
            Ok(backend) => Ok((Box::new(backend), None)),
            Err(e) => Ok((
                Box::new(CpuBackend::new(quad)),
                Some(format!("note: {e}; using the CPU backend")),
            )),
        },
    }
}

/// The state solver benchmarks time iterations from: Split-S's start, cruising at 8 m/s toward
/// the first gate, so rollouts cross gate planes as in a race.
#[must_use]
pub fn benchmark_state(track: &Track, quad: &QuadParams) -> State<f64> {
    let mut x = quad.hover_state(track.start.position, 0.0);
    x[V..V + 3].copy_from_slice(&[3.0, -7.0, 2.0]);
    x
}

/// The MPPI controller.
pub struct Mppi {
    params: MppiParams,
    quad: QuadParams,
    scalar_model: Constants<f32>,
    objective: Box<dyn Objective>,
    feasibility: Feasibility,
    backend: Box<dyn Backend>,
    /// Hand over to the CPU backend if the GPU fails (`--backend auto`).
    fall_back: bool,
    /// Nominal input sequence, `K` rotor-rate vectors.
    nominal: Vec<Input<f32>>,
    /// Nominal auxiliary input, `K` values (zero when the objective has none).
    aux_nominal: Vec<f32>,
    /// The prediction steps of the last control step.
    grid: StepGrid,
    /// Leading steps of the nominal that a plan set (an iteration, or [`Mppi::set_nominal`]); the
    /// warm start fills the others from the objective's feed-forward.
    planned: usize,
    iteration: u32,
    last_time_s: Option<f64>,
    /// State the last iteration's rollouts started from.
    last_x0: State<f32>,
    /// Largest acceleration the quadrotor can reach (full thrust plus gravity), m/s².
    max_accel_m_s2: f64,
    diagnostics: Diagnostics,
    /// The last iteration's kernel times, when the backend times them.
    kernels: Option<KernelTimes>,
}

impl Mppi {
    /// An MPPI controller for `quad` minimising `objective` plus `feasibility` on the CPU.
    ///
    /// # Errors
    /// [`ParamError`] if the parameters are out of range.
    pub fn new(
        params: MppiParams,
        quad: &QuadParams,
        objective: Box<dyn Objective>,
        feasibility: Feasibility,
    ) -> Result<Self, ParamError> {
        Self::with_backend(
            params,
            quad,
            objective,
            feasibility,
            Box::new(CpuBackend::new(quad)),
        )
    }

    /// An MPPI controller whose samples run on `backend`.
    ///
    /// # Errors
    /// [`ParamError`] if the parameters are out of range.
    pub fn with_backend(
        params: MppiParams,
        quad: &QuadParams,
        objective: Box<dyn Objective>,
        feasibility: Feasibility,
        backend: Box<dyn Backend>,
    ) -> Result<Self, ParamError> {
        params.validate()?;
        Ok(Self {
            quad: quad.clone(),
            scalar_model: quad.constants(),
            objective,
            feasibility,
            backend,
            fall_back: false,
            nominal: vec![[0.0; INPUT_DIM]; params.horizon],
            aux_nominal: vec![0.0; params.horizon],
            planned: 0,
            grid: params.grid(0.0),
            iteration: 0,
            last_time_s: None,
            last_x0: [0.0; STATE_DIM],
            max_accel_m_s2: 4.0 * quad.thrust_max_n / quad.mass_kg + crate::model::GRAVITY,
            diagnostics: Diagnostics::default(),
            kernels: None,
            params,
        })
    }

    /// An MPPI controller racing `track` with `objective` and the default feasibility costs.
    ///
    /// # Errors
    /// [`ParamError`] if the parameters are out of range.
    pub fn for_track(
        track: &Track,
        quad: &QuadParams,
        params: MppiParams,
        objective: Box<dyn Objective>,
    ) -> Result<Self, ParamError> {
        let feasibility = Feasibility::new(FeasibilityParams::default(), quad, track.frames());
        Self::new(params, quad, objective, feasibility)
    }

    /// Replaces the backend; with `fall_back`, a failing GPU backend hands over to the CPU.
    #[must_use]
    pub fn on_backend(mut self, backend: Box<dyn Backend>, fall_back: bool) -> Self {
        self.backend = backend;
        self.fall_back = fall_back;
        self
    }

    /// Times each GPU kernel from the next iteration on (`on`), or stops; returns whether the
    /// backend can ([`Mppi::kernel_times`] then reports them).
    pub fn time_kernels(&mut self, on: bool) -> bool {
        self.backend.time_kernels(on)
    }

    /// The last iteration's kernel times, when they are timed.
    #[must_use]
    pub fn kernel_times(&self) -> Option<KernelTimes> {
        self.kernels
    }

    /// Retunes the optimiser from the next step on, without a restart (the viewer's sliders):
    /// the nominal is kept, cut or padded when K changes, and the backend is resized
    /// when M or K change. Invalid parameters are refused and the old ones kept.
    ///
    /// # Errors
    /// [`RetuneError::Param`] for a value out of range, [`RetuneError::Gpu`] if the GPU cannot
    /// hold the new size (the old parameters stay in force).
    pub fn set_params(&mut self, params: MppiParams) -> Result<(), RetuneError> {
        params.validate()?;
        if (params.samples, params.horizon) != (self.params.samples, self.params.horizon) {
            self.backend.resize(&params)?;
        }
        self.nominal.resize(params.horizon, [0.0; INPUT_DIM]);
        self.aux_nominal.resize(params.horizon, 0.0);
        self.planned = self.planned.min(params.horizon);
        self.params = params;
        Ok(())
    }

    /// The parameters in use.
    #[must_use]
    pub fn params(&self) -> &MppiParams {
        &self.params
    }

    /// The nominal input sequence after the last update.
    #[must_use]
    pub fn nominal(&self) -> &[Input<f32>] {
        &self.nominal
    }

    /// The nominal auxiliary input after the last update (zeros when the objective has none).
    #[must_use]
    pub fn aux_nominal(&self) -> &[f32] {
        &self.aux_nominal
    }

    /// Replaces the nominal input sequence and the auxiliary input's (a reset, or a warm start
    /// from another plan); both lengths must be the horizon.
    ///
    /// # Panics
    /// If `nominal` or `aux` does not have `K` entries.
    pub fn set_nominal(&mut self, nominal: &[Input<f32>], aux: &[f32]) {
        assert_eq!(
            (nominal.len(), aux.len()),
            (self.params.horizon, self.params.horizon),
            "one input per horizon step"
        );
        self.nominal.copy_from_slice(nominal);
        self.aux_nominal.copy_from_slice(aux);
        self.planned = self.params.horizon;
    }

    /// Takes over `other`'s running plan (a controller rebuilt mid-race: another objective's
    /// weights, another backend): its nominal, how much of it was planned and on which steps, the
    /// time it was planned at and its iteration count, so that the next step shifts the plan by
    /// the time since then and draws the noise `other` would have. The objective's own state
    /// (gate progress's previous plan, for its temporal rule) is the new objective's: the step
    /// after a rebuild registers any predicted pass.
    ///
    /// # Panics
    /// If the two horizons differ.
    pub fn continue_plan(&mut self, other: &Self) {
        self.set_nominal(other.nominal(), other.aux_nominal());
        self.planned = other.planned;
        self.grid = other.grid;
        self.iteration = other.iteration;
        self.last_time_s = other.last_time_s;
    }

    /// Every sample of the last iteration (sample 0 is the unperturbed nominal).
    ///
    /// # Errors
    /// A GPU fault while reading them back.
    pub fn samples(&mut self) -> Result<Samples, GpuError> {
        self.backend
            .samples(self.params.samples, self.params.horizon)
    }

    /// One backend iteration; a GPU that fails with `fall_back` set is replaced by the CPU.
    fn iterate(&mut self, x0: &State<f32>, index: usize) -> Result<Stats, GpuError> {
        let job = Job {
            sigma_scale: self.params.sigma_decay.powf(index as f64) as f32,
            grid: self.grid,
            x0,
            iteration: self.iteration,
            params: &self.params,
            objective: &*self.objective,
            feasibility: &self.feasibility,
            aux: self.objective.aux_input(),
        };
        match self
            .backend
            .iterate(&job, &mut self.nominal, &mut self.aux_nominal)
        {
            // A failed iteration leaves the nominal as it was, so the CPU redoes the same one.
            Err(e) if self.fall_back => {
                eprintln!("warning: {e}; continuing on the CPU backend");
                self.backend = Box::new(CpuBackend::new(&self.quad));
                self.fall_back = false;
                self.backend
                    .iterate(&job, &mut self.nominal, &mut self.aux_nominal)
            }
            other => other,
        }
    }

    /// Shifts the nominal from the plan made at `last_s` on the steps `before` to the steps
    /// `grid` at `time_s`, interpolating between steps; the steps past the end of the old plan
    /// take the objective's feed-forward, or zero (hold the thrusts).
    fn warm_start(&mut self, last_s: f64, time_s: f64, before: StepGrid, grid: StepGrid) {
        let k_len = grid.horizon;
        let elapsed = (time_s - last_s).max(0.0);
        // Clamped: past the horizon every input comes from the feed-forward anyway.
        let shift = (elapsed / grid.dt_s).clamp(0.0, k_len as f64);
        // Where new step k starts in the old plan, in (fractional) old steps: a constant shift
        // for uniform steps; for growing ones, the old step holding the same instant.
        let position = |k: usize| {
            let (whole, frac) = if grid.is_uniform() && before.is_uniform() {
                (k + shift.floor() as usize, shift - shift.floor())
            } else {
                // The old step holding that instant, and how far into it (in time).
                let t = grid.start_s(k) + elapsed;
                let i = (before.at(t).floor().max(0.0) as usize).min(k_len + k);
                let frac = ((t - before.start_s(i)) / before.dt(i)).clamp(0.0, 1.0);
                (i, frac)
            };
            (whole, frac as f32)
        };
        let old = self.nominal.clone();
        let planned = self.planned;
        let objective = &*self.objective;
        let at = |i: usize| {
            if i < planned {
                return old[i];
            }
            let t0 = last_s + before.start_s(i);
            objective
                .feedforward(t0, t0 + before.dt(i))
                .unwrap_or([0.0; INPUT_DIM])
        };
        for (k, u) in self.nominal.iter_mut().enumerate() {
            let (whole, frac) = position(k);
            let (a, b) = (at(whole), at(whole + 1));
            *u = std::array::from_fn(|i| a[i] + (b[i] - a[i]) * frac);
        }
        let old = self.aux_nominal.clone();
        let at = |i: usize| old.get(i).copied().unwrap_or(0.0);
        for (k, v) in self.aux_nominal.iter_mut().enumerate() {
            let (whole, frac) = position(k);
            let (a, b) = (at(whole), at(whole + 1));
            *v = a + (b - a) * frac;
        }
    }

    /// Rolls `inputs` out from `x0` (scalar), returning states and acted inputs.
    fn rollout(
        &self,
        x0: &State<f32>,
        inputs: &[Input<f32>],
    ) -> (Vec<State<f32>>, Vec<Input<f32>>) {
        let mut states = vec![*x0];
        let mut acted_inputs = Vec::with_capacity(inputs.len());
        for (u, dt) in inputs.iter().zip(self.grid.dts()) {
            let (next, acted) = rk4_step(&self.scalar_model, states.last().unwrap_or(x0), u, dt);
            states.push(next);
            acted_inputs.push(acted);
        }
        (states, acted_inputs)
    }
}

impl Controller for Mppi {
    fn step(&mut self, time_s: f64, state: &State<f64>) -> Result<Input<f64>, ControlError> {
        let started = Instant::now();
        let speed = DVec3::new(state[V], state[V + 1], state[V + 2]).length();
        let before = self.grid;
        self.grid = self.params.grid(speed);
        let ctx = StepContext {
            time_s,
            state,
            grid: self.grid,
        };
        // The objective first, so that its feed-forward for the warm start's new steps knows
        // where the drone is now.
        self.objective.begin_step(&ctx);
        self.warm_start(
            self.last_time_s.unwrap_or(time_s),
            time_s,
            before,
            self.grid,
        );
        self.last_time_s = Some(time_s);
        let here = position_of(state);
        // As far as any rollout can fly: current speed plus full acceleration over the horizon.
        let horizon_s = self.grid.length_s();
        let reach = speed * horizon_s + 0.5 * self.max_accel_m_s2 * horizon_s * horizon_s;
        self.feasibility.prepare(here, reach);

        let x0 = state.map(|v| v as f32);
        // Each further iteration samples around the previous one's result (fresh noise: the
        // iteration counter keys it), refining the same step's plan.
        let mut stats = self.iterate(&x0, 0)?;
        self.planned = self.params.horizon;
        for index in 1..self.params.iterations {
            self.iteration = self.iteration.wrapping_add(1);
            stats = self.iterate(&x0, index)?;
        }

        let (states, inputs) = self.rollout(&x0, &self.nominal);
        self.last_x0 = x0;
        self.objective.end_step(
            &ctx,
            &Rollout {
                states: &states,
                inputs: &inputs,
                aux: if self.objective.aux_input().is_some() {
                    &self.aux_nominal
                } else {
                    &[]
                },
            },
        );
        self.iteration = self.iteration.wrapping_add(1);

        let d = &mut self.diagnostics;
        d.min_cost = stats.min_cost;
        d.effective_samples = stats.effective_samples;
        self.kernels = stats.kernels;
        d.target_gate = self.objective.target_gate();
        d.predicted = states.iter().map(position_of).collect();
        d.solve_s = started.elapsed().as_secs_f64();
        Ok(self.nominal[0].map(f64::from))
    }

    fn diagnostics(&self) -> &Diagnostics {
        &self.diagnostics
    }

    fn solver(&self) -> &'static str {
        "mppi"
    }

    fn objective(&self) -> &'static str {
        self.objective.name()
    }

    fn backend(&self) -> &'static str {
        self.backend.name()
    }

    fn adapter(&self) -> String {
        self.backend.adapter()
    }

    fn fan(&self) -> Option<FanSource<'_>> {
        self.backend.fan(self.params.lambda as f32)
    }

    fn sampled_paths(&mut self, n: usize) -> Vec<(f64, Vec<DVec3>)> {
        if n == 0 {
            return Vec::new();
        }
        let k_len = self.params.horizon;
        let samples = match self.samples() {
            Ok(samples) => samples,
            Err(e) => {
                eprintln!("warning: sampled trajectories not available: {e}");
                return Vec::new();
            }
        };
        let costs = &samples.costs;
        let mut order: Vec<usize> = (0..costs.len()).collect();
        let n = n.min(order.len());
        if n == 0 {
            return Vec::new();
        }
        order.select_nth_unstable_by(n - 1, |&a, &b| costs[a].total_cmp(&costs[b]));
        order.truncate(n);
        order.sort_by(|&a, &b| costs[a].total_cmp(&costs[b]));
        order
            .into_iter()
            .map(|m| {
                let (states, _) =
                    self.rollout(&self.last_x0, &samples.inputs[m * k_len..(m + 1) * k_len]);
                (costs[m], states.iter().map(position_of).collect())
            })
            .collect()
    }
}

#[cfg(test)]
mod tests;
