//! Gate progress's cost-to-go: the horizon's last state charged the least time a point mass
//! needs from it through its target gate and on to the gate `lookahead_gates` past the race's
//! target ([`crate::objective::point_mass`]), so a plan is valued by how the race goes on beyond
//! the horizon, priced from the gates alone.
//!
//! The lap's racing line (the velocity through each gate) is planned once; each control step
//! turns it into a small table, one row per number of gates a rollout may pass within its
//! horizon: the velocity through the gate it then aims at and the planned time from there on
//! (`GateProgress::gpu_params` uploads the same table to the WGSL twin). Every rollout is thus
//! measured to the same gate, whichever gates it passed on the way, and a pass is neither
//! rewarded nor charged by the switch of target: the time is continuous through the gate.

use super::{GateProgress, GateProgressParams};
use crate::model::{GRAVITY, LANES, LaneMask, LanePoint, Lanes};
use crate::objective::point_mass::{Accel, GatePlan, time_to_state};
use crate::track::GateFrame;

/// Rows of the table: rollouts that pass more gates within a horizon than one less than this
/// are measured as if they had passed that many (0.6 s is never that long).
pub(super) const CTG_ROWS: usize = 5;

/// The lap's plan for `params` through `frames`, when the cost-to-go is on.
pub(super) fn plan(params: &GateProgressParams, frames: &[GateFrame]) -> Option<GatePlan> {
    (params.lookahead_gates > 0 && params.cost_to_go_weight > 0.0).then(|| {
        GatePlan::new(
            &frames
                .iter()
                .map(|f| f.center.to_array())
                .collect::<Vec<_>>(),
            &frames
                .iter()
                .map(|f| f.normal.to_array())
                .collect::<Vec<_>>(),
            &[4.0, 8.0, 12.0],
            Accel {
                thrust: params.point_mass_accel_m_s2 * params.racing_line_thrust_share,
                ..accel(params)
            },
        )
        .retimed(accel(params))
    })
}

/// The point mass's acceleration: the thrust's, and gravity.
pub(super) fn accel(params: &GateProgressParams) -> Accel {
    Accel {
        thrust: params.point_mass_accel_m_s2,
        gravity: GRAVITY,
    }
}

impl GateProgress {
    /// The table for the race's target: row `j`, for a rollout `j` gates past it, holds the
    /// velocity through the gate it aims at and the planned time from that gate to the one
    /// `lookahead_gates` past the race's target (negative once it is behind).
    pub(super) fn cost_to_go_table(&self) -> Vec<[f32; 4]> {
        let Some(plan) = &self.plan else {
            return Vec::new();
        };
        let n = self.frames.len();
        let end = self.passed + self.params.lookahead_gates;
        (0..CTG_ROWS)
            .map(|j| {
                let gate = self.passed + j;
                let v = plan.velocities[gate % n];
                let tail = plan.tail_s(gate, end);
                [v[0] as f32, v[1] as f32, v[2] as f32, tail as f32]
            })
            .collect()
    }

    /// The weighted cost-to-go of lanes at `p` moving at `v`, lane `l` `ahead[l]` gates past the
    /// race's target: one evaluation per distinct row.
    #[inline(always)]
    pub(super) fn cost_to_go(&self, ahead: &[usize; LANES], p: &LanePoint, v: &LanePoint) -> Lanes {
        let n = self.frames.len();
        let accel = accel(&self.params);
        let row = |l: usize| ahead[l].min(CTG_ROWS - 1);
        let lo = (0..LANES).map(row).min().unwrap_or(0);
        let hi = (0..LANES).map(row).max().unwrap_or(0);
        let mut out = Lanes::splat(0.0);
        for j in lo..=hi {
            let bits = (0..LANES)
                .filter(|&l| row(l) == j)
                .fold(0, |b, l| b | 1 << l);
            if bits == 0 {
                continue;
            }
            let [vx, vy, vz, tail] = self.ctg_table[j];
            let centre = self.frames[(self.passed + j) % n].center;
            let to = centre.to_array().map(|c| Lanes::splat(c as f32));
            let through = [vx, vy, vz].map(Lanes::splat);
            let time = time_to_state(p, v, &to, &through, accel) + Lanes::splat(tail);
            out = Lanes::select(LaneMask::from_bits(bits), time, out);
        }
        Lanes::splat(self.params.cost_to_go_weight as f32) * out
    }
}
