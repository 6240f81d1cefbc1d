//! The race referee: gate passes, misses, crashes and laps, judged on the plant's own path.

use glam::DVec3;
use serde::{Deserialize, Serialize};

use crate::track::{Crossing, GateFrame, MISS_RADIUS_M};

/// Why a run ended early.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CrashReason {
    /// The quadrotor went below z = 0.
    Ground,
    /// The quadrotor flew through a gate's solid frame.
    GateFrame {
        /// Index of the gate on the track.
        gate: usize,
    },
}

impl std::fmt::Display for CrashReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Ground => write!(f, "hit the ground"),
            Self::GateFrame { gate } => write!(f, "hit the frame of gate {gate}"),
        }
    }
}

/// One gate flown through.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GatePass {
    /// Index of the gate on the track.
    pub gate: usize,
    /// Lap the pass belongs to (0-based).
    pub lap: u32,
    /// Time of the crossing, s.
    pub time_s: f64,
    /// Distance of the crossing point from the gate centre, m.
    pub offset_m: f64,
    /// Closest approach of the flown path to the gate centre around this pass, m.
    pub closest_m: f64,
}

/// What one plant step did in the race.
#[derive(Clone, Debug, PartialEq)]
pub enum Event {
    /// A gate was passed.
    Passed(GatePass),
    /// The target gate's plane was crossed beside its opening; it stays the target.
    Missed {
        /// Index of the gate on the track.
        gate: usize,
    },
    /// The run is over: crash.
    Crashed(CrashReason),
}

/// Keeps score of a race.
#[derive(Clone, Debug)]
pub struct Referee {
    frames: Vec<GateFrame>,
    gates_in_race: usize,
    passes: Vec<GatePass>,
    misses: usize,
    crash: Option<CrashReason>,
    /// Closest approach to the current target since it became the target.
    closest_to_target: f64,
}

impl Referee {
    /// A referee for `laps` laps through `frames`.
    #[must_use]
    pub fn new(frames: Vec<GateFrame>, laps: u32) -> Self {
        let gates_in_race = frames.len() * laps as usize;
        Self {
            frames,
            gates_in_race,
            passes: Vec::new(),
            misses: 0,
            crash: None,
            closest_to_target: f64::INFINITY,
        }
    }

    /// Index on the track of the gate to fly through next.
    #[must_use]
    pub fn target(&self) -> usize {
        self.passes.len() % self.frames.len()
    }

    /// Whether every gate of every lap has been passed.
    #[must_use]
    pub fn finished(&self) -> bool {
        self.passes.len() >= self.gates_in_race
    }

    /// The crash that ended the race, if any.
    #[must_use]
    pub fn crash(&self) -> Option<CrashReason> {
        self.crash
    }

    /// Gates passed, in order.
    #[must_use]
    pub fn passes(&self) -> &[GatePass] {
        &self.passes
    }

    /// Crossings of a target gate's plane beside its opening.
    #[must_use]
    pub fn misses(&self) -> usize {
        self.misses
    }

    /// Records that the quadrotor moved from `a` (at `t0`) to `b` (at `t1`); returns what happened.
    pub fn observe(&mut self, t0: f64, a: DVec3, t1: f64, b: DVec3) -> Option<Event> {
        if self.crash.is_some() || self.finished() {
            return None;
        }
        if !b.is_finite() {
            // Not a crash: the simulation ends such a run as `diverged` before it gets here.
            return None;
        }
        if b.z < 0.0 {
            return Some(self.crashed(CrashReason::Ground));
        }
        let target = self.target();
        // The last passed gate keeps collecting its closest approach until the next pass.
        if let Some(last) = self.passes.last_mut() {
            last.closest_m = last
                .closest_m
                .min(self.frames[last.gate].center.distance(b));
        }
        self.closest_to_target = self
            .closest_to_target
            .min(self.frames[target].center.distance(b));
        let mut event = None;
        for (gate, frame) in self.frames.iter().enumerate() {
            match frame.classify(a, b) {
                Crossing::Frame => return Some(self.crashed(CrashReason::GateFrame { gate })),
                Crossing::Through { offset_m, fraction } if gate == target => {
                    let pass = GatePass {
                        gate,
                        lap: (self.passes.len() / self.frames.len()) as u32,
                        time_s: t0 + (t1 - t0) * fraction,
                        offset_m,
                        closest_m: self.closest_to_target.min(offset_m),
                    };
                    event = Some(Event::Passed(pass));
                }
                Crossing::Beside { offset_m } if gate == target && offset_m <= MISS_RADIUS_M => {
                    event = Some(Event::Missed { gate });
                }
                _ => {}
            }
        }
        match &event {
            Some(Event::Passed(pass)) => {
                self.passes.push(pass.clone());
                let next = self.target();
                self.closest_to_target = self.frames[next].center.distance(b);
            }
            Some(Event::Missed { .. }) => self.misses += 1,
            _ => {}
        }
        event
    }

    fn crashed(&mut self, reason: CrashReason) -> Event {
        self.crash = Some(reason);
        Event::Crashed(reason)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::track::Track;

    fn referee() -> Referee {
        Referee::new(Track::resolve("circle").unwrap().frames(), 1)
    }

    #[test]
    fn counts_passes_in_order_only() {
        let mut r = referee();
        // Fly through gate 1 first (at (2, 3.464), direction (−0.866, 0.5)): not the target.
        let g1 = DVec3::new(2.0, 3.464, 1.5);
        let d1 = DVec3::new(-0.866, 0.5, 0.0);
        assert_eq!(r.observe(0.0, g1 - d1 * 0.1, 0.01, g1 + d1 * 0.1), None);
        // Gate 0 at (4, 0) facing +y.
        let e = r.observe(
            1.0,
            DVec3::new(4.2, -0.1, 1.5),
            1.01,
            DVec3::new(4.2, 0.1, 1.5),
        );
        let Some(Event::Passed(p)) = e else {
            panic!("{e:?}")
        };
        assert_eq!((p.gate, p.lap), (0, 0));
        assert!((p.time_s - 1.005).abs() < 1e-9 && (p.offset_m - 0.2).abs() < 1e-9);
        assert_eq!(r.target(), 1);
    }

    #[test]
    fn wrong_way_does_not_count_and_beside_is_a_miss() {
        let mut r = referee();
        let e = r.observe(
            0.0,
            DVec3::new(4.0, 0.1, 1.5),
            0.01,
            DVec3::new(4.0, -0.1, 1.5),
        );
        assert_eq!(e, None);
        let e = r.observe(
            0.0,
            DVec3::new(5.5, -0.1, 1.5),
            0.01,
            DVec3::new(5.5, 0.1, 1.5),
        );
        assert_eq!(e, Some(Event::Missed { gate: 0 }));
        assert_eq!((r.misses(), r.target(), r.passes().len()), (1, 0, 0));
        // Far beside the gate is flying elsewhere, not a miss.
        let e = r.observe(
            0.0,
            DVec3::new(9.0, -0.1, 1.5),
            0.01,
            DVec3::new(9.0, 0.1, 1.5),
        );
        assert_eq!((e, r.misses()), (None, 1));
    }

    #[test]
    fn frames_and_ground_crash() {
        let mut r = referee();
        let e = r.observe(
            0.0,
            DVec3::new(4.85, -0.1, 1.5),
            0.01,
            DVec3::new(4.85, 0.1, 1.5),
        );
        assert_eq!(e, Some(Event::Crashed(CrashReason::GateFrame { gate: 0 })));
        assert_eq!(
            r.observe(0.0, DVec3::ZERO, 0.0, DVec3::ZERO),
            None,
            "over after a crash"
        );
        let mut r = referee();
        let e = r.observe(
            0.0,
            DVec3::new(0.0, 0.0, 0.01),
            0.01,
            DVec3::new(0.0, 0.0, -0.01),
        );
        assert_eq!(e, Some(Event::Crashed(CrashReason::Ground)));
    }

    #[test]
    fn finishes_after_all_gates_and_tracks_closest_approach() {
        let track = Track::resolve("circle").unwrap();
        let mut r = Referee::new(track.frames(), 1);
        for (i, frame) in track.frames().iter().enumerate() {
            let side = frame.axis_w * 0.3;
            let t = i as f64;
            r.observe(
                t,
                frame.center + side - frame.normal * 0.5,
                t,
                frame.center + side - frame.normal * 0.01,
            );
            let e = r.observe(
                t,
                frame.center + side - frame.normal * 0.01,
                t + 0.01,
                frame.center + side + frame.normal * 0.01,
            );
            assert!(matches!(e, Some(Event::Passed(_))), "gate {i}: {e:?}");
        }
        assert!(r.finished());
        for p in r.passes() {
            assert!(p.closest_m <= 0.3 + 1e-9 && p.closest_m > 0.29, "{p:?}");
        }
    }
}
