//! The iteration block the kernels read once per thread from the iteration buffer (`Iteration` of
//! `shaders/mppi.wgsl`), with the model constants (`Model` of `shaders/model.wgsl`), each field
//! for field. The feasibility cost's block and the objective's lead the parameter buffer
//! (`Blocks`); the layout test (`tests.rs`) compares every one with its WGSL struct.

use bytemuck::{Pod, Zeroable};

use crate::model::QuadParams;

/// `Iteration` of `shaders/mppi.wgsl`, field for field.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
pub(super) struct IterationBlock {
    /// Start state: position, padded to four words.
    pub(super) x0_p: [f32; 4],
    /// Velocity, padded.
    pub(super) x0_v: [f32; 4],
    /// Attitude quaternion (w, x, y, z).
    pub(super) x0_q: [f32; 4],
    /// Body rates, padded.
    pub(super) x0_w: [f32; 4],
    /// Rotor thrusts.
    pub(super) x0_t: [f32; 4],
    /// Noise σ: collective, roll, pitch, yaw (N/s).
    pub(super) sigma: [f32; 4],
    /// The model constants.
    pub(super) model: ModelBlock,
    /// Samples M.
    pub(super) samples: u32,
    /// Horizon K.
    pub(super) horizon: u32,
    /// Noise seed.
    pub(super) seed: u32,
    /// Iteration counter (a noise key).
    pub(super) iteration: u32,
    /// Steps each noise draw is held for.
    pub(super) hold_steps: u32,
    /// Word of the parameter array where the objective's words start.
    pub(super) objective_offset: u32,
    /// `1 / λ`.
    pub(super) inv_lambda: f32,
    /// The first prediction step, s.
    pub(super) dt: f32,
    /// Which element of `params.blocks` holds this iteration's blocks: always 0, but read at run
    /// time, so that no uniform load of a block has a constant offset (lavapipe would inline
    /// those that feed a branch or a loop and recompile the kernels whenever they change).
    pub(super) blocks: u32,
    /// Ratio of each prediction step to the one before.
    pub(super) dt_growth: f32,
    /// Padding.
    pub(super) _pad1: u32,
    /// Padding.
    pub(super) _pad2: u32,
    /// The objective's auxiliary input: σ, min, max, -.
    pub(super) aux: [f32; 4],
}

/// `Model` of `shaders/model.wgsl`: the model constants, converted like the CPU's.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
pub(super) struct ModelBlock {
    /// Angular acceleration per roll, pitch, yaw rotor sum; -.
    pub(super) torque_gain: [f32; 4],
    /// `(Jy − Jz)/Jx`, `(Jz − Jx)/Jy`, `(Jx − Jy)/Jz`; -.
    pub(super) gyro_gain: [f32; 4],
    /// Drag coefficients; -.
    pub(super) drag: [f32; 4],
    /// `1/m`, `2/m`, -, `g`.
    pub(super) mass_gravity: [f32; 4],
    /// `T_min`, `T_max`, `|dT/dt|_max`, -.
    pub(super) limits: [f32; 4],
}

impl ModelBlock {
    /// The constants of `quad`.
    pub(super) fn new(quad: &QuadParams) -> Self {
        let c = quad.constants::<f32>();
        let drag = c.drag.unwrap_or([0.0; 3]);
        Self {
            torque_gain: [c.torque_gain[0], c.torque_gain[1], c.torque_gain[2], 0.0],
            gyro_gain: [c.gyro_gain[0], c.gyro_gain[1], c.gyro_gain[2], 0.0],
            drag: [drag[0], drag[1], drag[2], 0.0],
            mass_gravity: [c.inv_mass, c.two_inv_mass, 0.0, c.gravity],
            limits: [c.thrust_min, c.thrust_max, c.rate_max, 0.0],
        }
    }
}
