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
//!
//! A race ends at its last gate: there the cost-to-go stops ([`Finish`]). The line through the
//! last gates is chosen again for an end that flies on nowhere, so the finish is crossed at
//! whatever velocity is quickest instead of set up for a lap that is never flown, and a rollout
//! that passes the finish is charged nothing after it (`GateProgress::evaluate_lanes`): the lap's
//! line and the progress toward the next lap's first gate would charge it the turn toward that
//! gate. Measured on 2026-12-22 before this, the finish leg of Split-S lost 0.26–0.34 s to the
//! reference, which crosses it flat out, against 0.01–0.04 s on the same leg of the laps before.

use super::{GateProgress, GateProgressParams};
use crate::model::{GRAVITY, LANES, LaneMask, LanePoint, Lanes, lane_bits};
use crate::objective::point_mass::{Accel, GatePlan, signed_span, time_to_state};
use crate::track::GateFrame;

/// Rows of the table: rollouts that pass more gates within a horizon than one less than this
/// are measured as if they had passed that many (0.6 s is never that long).
pub(super) const CTG_ROWS: usize = 5;

/// The racing line through a race's last gates ([`GatePlan::finish`]).
#[derive(Clone, Debug)]
pub(super) struct Finish {
    /// The race's index of the chain's first gate (passes counted on through the laps): its
    /// velocity is the lap line's.
    first: usize,
    /// The chain from that gate to the finish.
    chain: GatePlan,
}

impl Finish {
    /// The finish of a race of `gates` passes flown on the lap line `lap`, the line chosen again
    /// over the last `lookahead_gates` (at the same acceleration as the lap's).
    pub(super) fn new(params: &GateProgressParams, lap: &GatePlan, gates: usize) -> Self {
        let n = lap.positions.len();
        let last = gates.max(1) - 1;
        let first = last.saturating_sub(params.lookahead_gates);
        let positions: Vec<_> = (first..=last).map(|g| lap.positions[g % n]).collect();
        let velocities = (first..=last).map(|g| lap.velocities[g % n]).collect();
        let chain = GatePlan::finish(&positions, velocities, choice_accel(params));
        Self {
            first,
            chain: chain.retimed(accel(params)),
        }
    }

    /// The race's last gate.
    fn last(&self) -> usize {
        self.first + self.chain.positions.len() - 1
    }
}

/// The line a race flies: the lap's, and its finish's through the last gates. Gates are the
/// race's (passes counted on through the laps).
struct RaceLine<'a> {
    lap: &'a GatePlan,
    finish: Option<&'a Finish>,
}

impl RaceLine<'_> {
    /// The finish's chain and gate `g`'s place on it, if `g` lies on it.
    fn on_finish(&self, g: usize) -> Option<(&GatePlan, usize)> {
        self.finish
            .filter(|f| g >= f.first)
            .map(|f| (&f.chain, g - f.first))
    }

    /// The velocity through gate `g`.
    fn velocity(&self, g: usize) -> [f64; 3] {
        match self.on_finish(g) {
            Some((chain, i)) => chain.velocities[i],
            None => self.lap.velocities[g % self.lap.positions.len()],
        }
    }

    /// The time from gate `from` to gate `to`, negative when `to` lies before `from`.
    fn tail_s(&self, from: usize, to: usize) -> f64 {
        signed_span(from, to, |k| match self.on_finish(k) {
            Some((chain, i)) => chain.segment_s[i],
            None => self.lap.segment_s[k % self.lap.positions.len()],
        })
    }
}

/// The acceleration at which the racing line's gate velocities are chosen
/// ([`GateProgressParams::racing_line_thrust_share`] of the point mass's).
fn choice_accel(params: &GateProgressParams) -> Accel {
    Accel {
        thrust: params.point_mass_accel_m_s2 * params.racing_line_thrust_share,
        ..accel(params)
    }
}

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
            choice_accel(params),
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
    /// The gates the race still has to pass (`usize::MAX`: a race without end).
    pub(super) fn passes_left(&self) -> usize {
        self.finish
            .as_ref()
            .map_or(usize::MAX, |f| (f.last() + 1).saturating_sub(self.passed))
    }

    /// The table for the race's target: row `j`, for a rollout `j` gates past it, holds the
    /// velocity through the gate it aims at and the planned time from that gate to the one
    /// `lookahead_gates` past the race's target, or to the finish if that comes first
    /// (negative once it is behind). Rows past the finish are zeros: no rollout reads them.
    pub(super) fn cost_to_go_table(&self) -> Vec<[f32; 4]> {
        let Some(lap) = &self.plan else {
            return Vec::new();
        };
        let line = RaceLine {
            lap,
            finish: self.finish.as_ref(),
        };
        let last = self.finish.as_ref().map_or(usize::MAX, Finish::last);
        let end = (self.passed + self.params.lookahead_gates).min(last);
        (0..CTG_ROWS)
            .map(|j| {
                let gate = self.passed + j;
                if gate > last {
                    return [0.0; 4];
                }
                let v = line.velocity(gate);
                let tail = line.tail_s(gate, end);
                [v[0] as f32, v[1] as f32, v[2] as f32, tail as f32]
            })
            .collect()
    }

    /// The weighted cost-to-go of lanes at `p` moving at `v`, lane `l` `ahead[l]` gates past the
    /// race's target: one evaluation per distinct row, none for lanes past the finish.
    #[inline(always)]
    pub(super) fn cost_to_go(&self, ahead: &[usize; LANES], p: &LanePoint, v: &LanePoint) -> Lanes {
        let n = self.frames.len();
        let accel = accel(&self.params);
        let left = self.passes_left();
        let row = |l: usize| ahead[l].min(CTG_ROWS - 1);
        let lo = (0..LANES).map(row).min().unwrap_or(0);
        let hi = (0..LANES).map(row).max().unwrap_or(0);
        let mut out = Lanes::splat(0.0);
        for j in lo..=hi {
            let bits = lane_bits(|l| row(l) == j && ahead[l] < left);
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
