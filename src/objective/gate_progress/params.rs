//! The gate-progress objective's parameters: its weights and the forms each term can take,
//! every one a knob (`setup::knobs`) and a key of a settings file.

use serde::{Deserialize, Serialize};

/// How the `Q_near` term measures nearness to the current gate.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum QNearMode {
    /// The paper's form: `Q_near ‖p − p_gate‖²` for states within the threshold.
    Distance,
    /// `Q_near (1 − d²/r²) ‖lateral offset from the gate axis‖²` for states within the threshold
    /// `r` that have not passed the gate: continuous at the threshold and zero on the axis.
    Lateral,
}

/// When a predicted state that flew through its target gate may switch to the next gate.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum TemporalRule {
    /// Every geometric pass switches.
    Off,
    /// Only if the previous control step's nominal state at the same step index was still in
    /// front of the gate (the paper's rule, read literally).
    SameStep,
    /// Only if the previous control step's nominal was still in front of the gate at the same
    /// time (its trajectory interpolated to this step's prediction times).
    SameTime,
}

/// How the cost-to-go treats the race's end.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum RaceEnd {
    /// The race ends at its last gate: the line through the last gates is chosen for an end
    /// that flies on nowhere, and nothing after the last gate is charged
    /// (`cost_to_go::Finish`).
    Finish,
    /// As if the laps went on: the lap's line to the end, progress toward the next lap's first
    /// gate after the last (the form before 2026-12-22's finish).
    Endless,
}

/// How progress toward the target gate is measured.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum ProgressMeasure {
    /// The paper's eq. 7: the change of the squared distance, m².
    Squared,
    /// The change of the distance times `linear_progress_weight`: a metre of progress is worth
    /// the same far from the gate and near it (squared, it is worth `2d`: ten times more 5 m away
    /// than 0.5 m away, so the drone rushes toward each gate and dawdles at it).
    Linear,
}

/// Parameters of the gate-progress objective.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GateProgressParams {
    /// How progress is measured.
    pub progress: ProgressMeasure,
    /// Cost per metre of progress with [`ProgressMeasure::Linear`]. 16 against the pass reward's
    /// 80 per m² (`center_weight`): at 10 the drone traded speed for centred passes (seeds 1–5,
    /// c060b50: time ratios 1.084 / 1.144 / 1.270 on circle / figure-8 / Split-S against
    /// 1.068 / 1.121 / 1.220 at 16, passing 0.28–0.30 m from the centres instead of 0.32–0.33 m).
    /// 16 is the paper's form's; 32 the default's since 2026-12-22, with the cost-to-go at 110 per
    /// s, its racing line at 0.65 of the thrust
    /// ([`GateProgressParams::racing_line_thrust_share`]) and a centre weight of 90 (80 passed
    /// Split-S 0.402 m from the centres on average, over the 0.40 m the references are held to).
    pub linear_progress_weight: f64,
    /// Weight of the near-gate term `Q_near`.
    pub q_near: f64,
    /// Distance from the gate centre within which `Q_near` acts, m.
    pub near_threshold_m: f64,
    /// Form of the near-gate term.
    pub q_near_mode: QNearMode,
    /// The paper's temporal condition on predicted gate passes. Off by default since 2026-12-22:
    /// with the cost-to-go the time is continuous through a gate, and the rule only holds back
    /// rollouts that pass earlier than the last plan (seeds 1–2, look-ahead 3 at 25 per s:
    /// 1.036 / 1.098 / 1.090 on circle / figure-8 / Split-S off, 1.145 / 1.150 / 1.133 with it).
    pub temporal_rule: TemporalRule,
    /// Cost per m² of crossing offset from the gate centre when a rollout flies through its target,
    /// counted from the opening's corner `r` (so a pass is a reward of up to
    /// `center_weight · (r² − center_free_radius_m²)`).
    pub center_weight: f64,
    /// Passes this close to the centre earn the full reward, m: the tolerance the references are
    /// planned with, so that the objective may cut a gate's corner as far as the reference does
    /// (rewarding the very centre flew every track 2–10 % slower, passing at 0.22 m mean). Held
    /// below each opening's corner radius, so that a pass is never charged.
    pub center_free_radius_m: f64,
    /// Cost of a rollout crossing its target gate's plane beside the opening (a miss).
    pub miss_penalty: f64,
    /// How far from the gate centre a rollout's crossing of the target plane is charged as a
    /// miss, m. Far wider than the referee's miss radius: a drone that slips past the plane
    /// anywhere ends up behind the gate, and a myopic objective cannot find its way back.
    pub miss_radius_m: f64,
    /// Measure progress for states behind the target gate along the way around its frame. The
    /// paper's distance to the centre has a minimum behind the gate, where a drone that slipped
    /// past the plane hovers for ever; in front of the gate the two measures are identical.
    pub detour_behind: bool,
    /// Cost per second of the **time-to-go**: the least time in which a point mass at the
    /// horizon's last state (its position and velocity) reaches its target gate (0: off, the
    /// default). The progress term sees only the horizon; this one prices where its last state is
    /// heading, so a rollout that leaves a gate fast in the wrong direction for the next one pays
    /// for the turn it has not flown yet. At 25 (seeds 1–5, 7cfc61c) Split-S, where the drone
    /// leaves gates[2] at 20 m/s and swings wide of gates[3], flew 1.146 instead of 1.220 (median
    /// time ratios), but the circle 1.118 instead of 1.068 and figure-8 1.135 instead of 1.121:
    /// every terminal term tried until then cost the circle its pace, so it is a knob, not a
    /// default; the cost-to-go through the next gates ([`GateProgressParams::lookahead_gates`])
    /// replaced it as the default's terminal term on 2026-12-22.
    pub time_weight: f64,
    /// The point mass's acceleration, in any direction and without gravity, m/s². A shaping
    /// constant, not the drone's (32 m/s² with gravity flew every track slower: circle 1.12,
    /// figure-8 1.16 at a weight of 40); 60 flew Split-S fastest of 20–130.
    pub time_accel_m_s2: f64,
    /// How far in front of a gate's centre the time-to-go aims first, m (0: straight at the
    /// centre): coming at a gate from its side pays for the turn into it.
    pub time_aim_m: f64,
    /// Speed along a gate's normal, through its centre, from which the time-to-go to the next
    /// gate is what a switch to it takes off (the time-to-go's share of the handover), m/s.
    pub time_handover_speed_m_s: f64,
    /// Gates the **cost-to-go** looks ahead (0: off, the paper's form): the horizon's last state
    /// is charged the least time a point mass needs from it through its target gate and on to the
    /// gate this many past the race's target (`cost_to_go`). At 3 and 25 per s (seeds 1–5,
    /// 2026-12-22) the median time ratios went from 1.068 / 1.121 / 1.220 to 1.040 / 1.107 / 1.096
    /// on circle / figure-8 / Split-S, and on the evaluation tracks, never tuned on, from
    /// 1.338 / 1.682 / 1.268 / 1.354 to 1.187 / 1.367 / 1.086 / 1.150 (hairpin / oval / dive /
    /// slalom).
    pub lookahead_gates: usize,
    /// Cost per second of the cost-to-go: 110 since 2026-12-22 (25 before, when the racing line
    /// was chosen at the full thrust and a heavier weight slowed the circle and figure-8).
    pub cost_to_go_weight: f64,
    /// The point mass's largest acceleration from its thrust, in any direction, m/s² (the
    /// default quadrotor's four rotors over its mass, 4 · 6.879 N / 0.85 kg; the setup gives the
    /// quadrotor's own).
    pub point_mass_accel_m_s2: f64,
    /// The share of [`GateProgressParams::point_mass_accel_m_s2`] at which the lap's racing line
    /// (the velocity through each gate) is chosen, (0, 1]; the planned times from each gate on
    /// stay at the full acceleration. The point mass turns without an attitude to turn, so at
    /// its full acceleration it plans gate crossings faster than the drone flies them (figure-8:
    /// 8.9 and 11.7 m/s against the reference's 7.1 and 10.4); a line chosen at a lower share
    /// crosses them slower. With 0.65, a cost-to-go of 110 per s and a progress weight of 32 (the
    /// default since 2026-12-22, with a centre weight of 90; before: 1, 25, 16 and 80) the tuning
    /// set's medians (seeds 1–5) went from 1.029 / 1.087 / 1.080 to 1.026 / 1.049 / 1.049: a line
    /// the drone can fly can be trusted with more weight.
    pub racing_line_thrust_share: f64,
    /// How the race's end is priced: at the finish since 2026-12-22 (tuning set, seeds 1–5, three
    /// iterations: 1.026 / 1.049 / 1.049 → 1.029 / 1.043 / 1.038; evaluation set 1.018–1.077,
    /// every track faster than 1.038–1.101 before, the hairpin by 5.5 %).
    pub race_end: RaceEnd,
}

impl Default for GateProgressParams {
    fn default() -> Self {
        Self {
            progress: ProgressMeasure::Linear,
            linear_progress_weight: 32.0,
            q_near: 1.0,
            near_threshold_m: 2.0,
            q_near_mode: QNearMode::Lateral,
            temporal_rule: TemporalRule::Off,
            center_weight: 90.0,
            center_free_radius_m: 0.3,
            miss_penalty: 1.0e3,
            miss_radius_m: 50.0,
            detour_behind: true,
            time_weight: 0.0,
            time_accel_m_s2: 60.0,
            time_aim_m: 1.0,
            time_handover_speed_m_s: 10.0,
            lookahead_gates: 3,
            cost_to_go_weight: 110.0,
            point_mass_accel_m_s2: 4.0 * 6.879 / 0.85,
            racing_line_thrust_share: 0.65,
            race_end: RaceEnd::Finish,
        }
    }
}
