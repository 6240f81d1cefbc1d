//! The contouring objective (MPCC, paper eq. 10): follow the reference's geometric path as fast
//! as the path allows, with the progress `θ` along it as an extra state.
//!
//! The augmented state `θ, v_θ` is integrated inside the cost from the auxiliary input
//! `Δv_θ` (the progress acceleration, sampled by MPPI like the rotor inputs, range ±20 per
//! Table I): `v_{θ,k+1} = clamp(v_{θ,k} + Δv_θ,k Δt, 0, v_θ,max)`, `θ_{k+1} = θ_k + v_{θ,k+1} Δt`.
//! Each predicted state is charged its lag error (along the path tangent at `θ_k`) and contour
//! error (across it), its body rates, `Δv_θ²`, the rotor-thrust rates, and rewarded `μ v_θ`.
//! At every iteration `θ_0` is the measured position projected onto the path near the last
//! `θ_0`, and `v_{θ,0}` the measured velocity along the path's tangent.

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};
use glam::DVec3;
use serde::{Deserialize, Serialize};

use super::{AuxInput, LaneRollouts, Objective, PackedRollouts, Rollout, StepContext};
use crate::model::{Input, LANES, LanePoint, Lanes, Real, W, dot, lane_position, position_of};
use crate::reference::{ArcPath, Trajectory};

/// Weights and limits of the contouring cost.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ContouringParams {
    /// `q_l`: per m² of lag error.
    pub lag: f64,
    /// `q_c`: per m² of contour error. 200 for MPPI: 400 flew figure-8 3–5 % slower (seeds 1–5:
    /// 1.074–1.103 against 1.032–1.054 of the reference time; circle and Split-S within each
    /// other's range), passing the gates 0.29–0.37 m from their centres instead of 0.30–0.32 m.
    pub contour: f64,
    /// `Q_ω`: per (rad/s)² of body rate.
    pub body_rate: f64,
    /// `r_Δv`: per (m/s²)² of progress acceleration.
    pub progress_accel: f64,
    /// `R_ΔT`: per (N/s)² of rotor-thrust rate.
    pub thrust_rate: f64,
    /// `μ`: reward per m/s of progress speed. 2, for both solvers: MPPI, sampling narrowly around
    /// the reference's inputs, flew 0.4–3.6 % over the reference time at 2 and 0.8–6.4 % at 8
    /// (seeds 1–3; at 32 it missed gates); the OCP at 5 entered Split-S's second turn at 18 m/s
    /// and hit the ground.
    pub progress: f64,
    /// `v_θ,max`, m/s.
    pub progress_speed_max: f64,
    /// Range of `Δv_θ`, ± m/s² (Table I: 20).
    pub progress_accel_max: f64,
    /// Sampling σ of `Δv_θ`, m/s².
    pub progress_accel_sigma: f64,
}

impl Default for ContouringParams {
    fn default() -> Self {
        Self {
            lag: 20.0,
            contour: 200.0,
            body_rate: 0.01,
            progress_accel: 1e-3,
            thrust_rate: 1e-5,
            progress: 2.0,
            progress_speed_max: 30.0,
            progress_accel_max: 20.0,
            progress_accel_sigma: 10.0,
        }
    }
}

impl ContouringParams {
    /// Checks the limits the cost clamps to.
    ///
    /// # Errors
    /// A sentence naming the field out of range.
    pub fn validate(&self) -> Result<(), String> {
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if !positive(self.progress_speed_max) {
            return Err(format!(
                "v_θ,max {} m/s must be positive",
                self.progress_speed_max
            ));
        }
        if !positive(self.progress_accel_max)
            || self.progress_accel_sigma.is_nan()
            || self.progress_accel_sigma < 0.0
        {
            return Err(format!(
                "Δv_θ range ±{} and σ {} must be positive",
                self.progress_accel_max, self.progress_accel_sigma
            ));
        }
        Ok(())
    }
}

/// The contouring objective over the path of a shared reference.
#[derive(Clone, Debug)]
pub struct Contouring {
    params: ContouringParams,
    reference: Arc<Trajectory>,
    path: ArcPath,
    /// Progress of the measured state, m.
    theta0: f64,
    /// Progress speed of the measured state, m/s.
    speed0: f64,
    /// Prediction step, s.
    dt: f64,
    /// Prediction steps.
    horizon: usize,
    /// Whether `theta0` has been found once.
    located: bool,
    /// How far the reference is ahead of the race clock where the drone is now (the reference's
    /// time at `theta0` minus the measured state's time), s.
    reference_lead_s: f64,
}

/// The parameters of the WGSL twin, `ObjectiveParams` of `shaders/contouring.wgsl` field for
/// field (`mppi::gpu`'s layout test compares the two); the path window follows in the words.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub(crate) struct ContouringBlock {
    /// Progress of the measured state from the window's first point, m.
    pub(crate) theta0: f32,
    /// Progress speed of the measured state, m/s.
    pub(crate) speed0: f32,
    /// Prediction step, s.
    pub(crate) dt: f32,
    /// Points of the path window in the words.
    pub(crate) points: u32,
    /// [`ContouringParams::lag`].
    pub(crate) lag: f32,
    /// [`ContouringParams::contour`].
    pub(crate) contour: f32,
    /// [`ContouringParams::body_rate`].
    pub(crate) body_rate: f32,
    /// [`ContouringParams::progress_accel`].
    pub(crate) progress_accel: f32,
    /// [`ContouringParams::thrust_rate`].
    pub(crate) thrust_rate: f32,
    /// [`ContouringParams::progress`].
    pub(crate) progress: f32,
    /// [`ContouringParams::progress_speed_max`].
    pub(crate) speed_max: f32,
    /// Padding to a multiple of 16 bytes.
    pub(crate) _pad0: u32,
}

impl Contouring {
    /// Contouring along the path of `reference`.
    #[must_use]
    pub fn new(params: ContouringParams, reference: Arc<Trajectory>) -> Self {
        let path = ArcPath::from_trajectory(&reference);
        Self {
            params,
            reference,
            path,
            theta0: 0.0,
            speed0: 0.0,
            dt: 0.03,
            horizon: 20,
            located: false,
            reference_lead_s: 0.0,
        }
    }
}

impl Contouring {
    /// The costs of `LANES` rollouts: `θ` integrated as its advance from `θ_0`, so that `f32`
    /// keeps its precision on long paths (as in the WGSL twin).
    fn lane_cost(&self, rollouts: &LaneRollouts<'_>) -> Lanes {
        let p = &self.params;
        let c = |v: f64| Lanes::splat(v as f32);
        let (zero, dt, speed_max) = (c(0.0), c(self.dt), c(p.progress_speed_max));
        let (mut advanced, mut speed) = (zero, c(self.speed0));
        let mut cost = zero;
        for (k, state) in rollouts.states.iter().enumerate().skip(1) {
            let accel = rollouts.aux[k - 1];
            speed = (speed + accel * dt).clamp_to(zero, speed_max);
            advanced = advanced + speed * dt;
            let (on_path, tangent) = self.path.sample_lanes(self.theta0, advanced);
            let position = lane_position(state);
            let error: LanePoint = std::array::from_fn(|i| position[i] - on_path[i]);
            let lag = dot(&error, &tangent);
            let across: LanePoint = std::array::from_fn(|i| error[i] - lag * tangent[i]);
            let contour = dot(&across, &across);
            let w = &state[W..W + 3];
            let rates = w[0] * w[0] + w[1] * w[1] + w[2] * w[2];
            let u = &rollouts.inputs[k - 1];
            let thrust_rates = u[0] * u[0] + u[1] * u[1] + u[2] * u[2] + u[3] * u[3];
            cost = cost
                + c(p.lag) * lag * lag
                + c(p.contour) * contour
                + c(p.body_rate) * rates
                + c(p.progress_accel) * accel * accel
                + c(p.thrust_rate) * thrust_rates
                - c(p.progress) * speed;
        }
        cost
    }
}

impl Objective for Contouring {
    fn name(&self) -> &'static str {
        "contouring"
    }

    fn begin_step(&mut self, ctx: &StepContext<'_>) {
        let v = DVec3::new(ctx.state[3], ctx.state[4], ctx.state[5]);
        (self.theta0, self.speed0) = self.path.locate(
            ctx.time_s,
            position_of(ctx.state),
            v,
            self.located.then_some(self.theta0),
            self.params.progress_speed_max,
        );
        self.located = true;
        self.reference_lead_s = self.path.time_at_arc_length(self.theta0) - ctx.time_s;
        self.dt = ctx.grid.dt_s;
        self.horizon = ctx.grid.horizon;
    }

    fn cost(&self, rollout: &Rollout<'_>) -> f64 {
        // The rollout in every lane of the SIMD form.
        self.lane_cost(&PackedRollouts::splat(rollout).view())
            .lane(0)
            .into()
    }

    fn lane_costs(&self, rollouts: &LaneRollouts<'_>) -> [f64; LANES] {
        self.lane_cost(rollouts).to_array().map(f64::from)
    }

    fn wgsl(&self) -> Option<&'static str> {
        Some(include_str!("../../shaders/contouring.wgsl"))
    }

    fn gpu_params(&self, block: &mut Vec<u8>, words: &mut Vec<f32>) {
        // The path window a rollout can reach (progress at most v_θ,max over the horizon, plus
        // a metre either side) in the words, then the twin's block, which says where it starts.
        let p = &self.params;
        let reach = p.progress_speed_max * self.dt * self.horizon as f64;
        let (base, count) =
            self.path
                .push_gpu_window(self.theta0 - 1.0, self.theta0 + reach + 1.0, words);
        block.extend_from_slice(bytemuck::bytes_of(&ContouringBlock {
            theta0: (self.theta0 - base) as f32,
            speed0: self.speed0 as f32,
            dt: self.dt as f32,
            points: count as u32,
            lag: p.lag as f32,
            contour: p.contour as f32,
            body_rate: p.body_rate as f32,
            progress_accel: p.progress_accel as f32,
            thrust_rate: p.thrust_rate as f32,
            progress: p.progress as f32,
            speed_max: p.progress_speed_max as f32,
            _pad0: 0,
        }));
    }

    fn aux_input(&self) -> Option<AuxInput> {
        let p = &self.params;
        Some(AuxInput {
            sigma: p.progress_accel_sigma as f32,
            min: -p.progress_accel_max as f32,
            max: p.progress_accel_max as f32,
        })
    }

    fn reference(&self) -> Option<&Trajectory> {
        Some(&self.reference)
    }

    fn feedforward(&self, t0_s: f64, t1_s: f64) -> Option<Input<f32>> {
        // The reference's inputs where it was at the drone's progress, on from there at the
        // reference's own pace.
        let lead = self.reference_lead_s;
        let u = self.reference.mean_input(t0_s + lead, t1_s + lead);
        Some(u.map(|v| v as f32))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{QuadParams, State};
    use crate::objective::StepGrid;
    use crate::reference::Sample;

    /// A straight 20 m path along +x at 10 m/s.
    fn straight() -> Arc<Trajectory> {
        let samples = (0..=20)
            .map(|i| {
                let t = f64::from(i) * 0.1;
                let mut x = QuadParams::default().hover_state([10.0 * t, 0.0, 1.0], 0.0);
                x[3] = 10.0;
                Sample { t, x, u: [0.0; 4] }
            })
            .collect();
        Arc::new(Trajectory { samples })
    }

    fn cost_of(o: &Contouring, offset_y: f32, speed: f32, aux: f32) -> f64 {
        let dt = 0.03f32;
        let states: Vec<State<f32>> = (0..=10)
            .map(|k| {
                let mut x = [0.0f32; crate::model::STATE_DIM];
                x[0] = speed * dt * k as f32;
                x[1] = offset_y;
                x[2] = 1.0;
                x[6] = 1.0;
                x
            })
            .collect();
        o.cost(&Rollout {
            states: &states,
            inputs: &[[0.0; 4]; 10],
            aux: &[aux; 10],
        })
    }

    #[test]
    fn progress_is_rewarded_and_leaving_the_path_is_charged() {
        let mut o = Contouring::new(ContouringParams::default(), straight());
        let mut x = QuadParams::default().hover_state([0.0, 0.0, 1.0], 0.0);
        x[3] = 5.0;
        o.begin_step(&StepContext {
            time_s: 0.0,
            state: &x,
            grid: StepGrid::uniform(0.03, 10),
        });
        assert!((o.speed0 - 5.0).abs() < 1e-9);
        // Flying the path while progress keeps up: cheaper accelerating than holding back.
        let on_path = cost_of(&o, 0.0, 5.0, 0.0);
        assert!(
            cost_of(&o, 0.5, 5.0, 0.0) > on_path + 1.0,
            "contour error is charged"
        );
        assert!(on_path < 0.0, "progress is a reward: {on_path}");
        assert_eq!(
            o.aux_input(),
            Some(AuxInput {
                sigma: 10.0,
                min: -20.0,
                max: 20.0
            })
        );
    }

    #[test]
    fn lanes_are_costed_independently_of_each_other() {
        // Eight rollouts with different offsets, speeds and progress accelerations, so each lane
        // samples the path at its own progress.
        let mut o = Contouring::new(ContouringParams::default(), straight());
        let x = QuadParams::default().hover_state([1.0, 0.0, 1.0], 0.0);
        o.begin_step(&StepContext {
            time_s: 0.1,
            state: &x,
            grid: StepGrid::uniform(0.03, 10),
        });
        let case = |l: usize| (0.1 * l as f32, 2.0 + 2.0 * l as f32, 4.0 * l as f32 - 14.0);
        let rollout = |l: usize| {
            let (offset_y, speed, aux) = case(l);
            let states: Vec<State<f32>> = (0..=10)
                .map(|k| {
                    let mut s = [0.0f32; crate::model::STATE_DIM];
                    s[0] = 1.0 + speed * 0.03 * k as f32;
                    s[1] = offset_y;
                    s[2] = 1.0;
                    s[6] = 1.0;
                    s[W] = 0.5 * l as f32;
                    s
                })
                .collect();
            (states, [[l as f32; 4]; 10], [aux; 10])
        };
        let each: Vec<_> = (0..LANES).map(rollout).collect();
        let rollouts: [Rollout<'_>; LANES] = std::array::from_fn(|l| Rollout {
            states: &each[l].0,
            inputs: &each[l].1,
            aux: &each[l].2,
        });
        let costs = o.lane_costs(&PackedRollouts::pack(&rollouts).view());
        for (l, rollout) in rollouts.iter().enumerate() {
            let alone = o.cost(rollout);
            assert!(
                (costs[l] - alone).abs() <= 1e-6 * alone.abs().max(1.0),
                "lane {l}: {} vs {alone}",
                costs[l]
            );
        }
        assert!(
            costs[7] > costs[0] + 10.0,
            "the farther lanes pay their contour error"
        );
    }

    #[test]
    fn switched_on_mid_race_it_finds_the_lap_being_flown() {
        // The circle repeats itself each lap: a nearest-point search alone would find lap 1.
        let reference = Arc::new(Trajectory::builtin("circle").unwrap());
        let mut o = Contouring::new(ContouringParams::default(), Arc::clone(&reference));
        let t = 0.6 * reference.duration_s();
        o.begin_step(&StepContext {
            time_s: t,
            state: &reference.state_at(t),
            grid: StepGrid::uniform(0.03, 20),
        });
        let expected = o.path.arc_length_at_time(t);
        assert!(
            (o.theta0 - expected).abs() < 0.1,
            "{} vs {expected}",
            o.theta0
        );
        assert!(expected > 0.5 * o.path.length());
    }

    #[test]
    fn its_feed_forward_is_the_reference_where_the_drone_is() {
        // 0.2 s behind the reference: the inputs are the reference's of 0.2 s earlier.
        let reference = Arc::new(Trajectory::builtin("circle").unwrap());
        let mut o = Contouring::new(ContouringParams::default(), Arc::clone(&reference));
        let (t, behind) = (2.0, 0.2);
        o.begin_step(&StepContext {
            time_s: t,
            state: &reference.state_at(t - behind),
            grid: StepGrid::uniform(0.03, 20),
        });
        assert!(
            (o.reference_lead_s + behind).abs() < 0.01,
            "{}",
            o.reference_lead_s
        );
        let later = t + 0.3;
        let want = reference.mean_input(
            later + o.reference_lead_s,
            later + 0.03 + o.reference_lead_s,
        );
        let got = o.feedforward(later, later + 0.03).unwrap();
        for (g, w) in got.iter().zip(want) {
            assert!((f64::from(*g) - w).abs() < 1e-4, "{g} vs {w}");
        }
    }
}
