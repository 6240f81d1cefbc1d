//! A trajectory judged by the referee: the race a planned or loaded reference flies, so that a
//! run can be compared with it leg by leg, and the check that it flies the track at all.

use std::path::Path;

use super::{GatePass, Referee};
use crate::model::position_of;
use crate::reference::{ReferenceError, Trajectory};
use crate::track::Track;

/// The referee of a `laps`-lap race on `track` after watching `trajectory` at 1 ms steps: its
/// gate passes are where a drone on the trajectory passes them.
///
/// # Panics
/// If the trajectory has no samples (a loaded or planned one always has).
#[must_use]
pub fn judge(trajectory: &Trajectory, track: &Track, laps: u32) -> Referee {
    let mut referee = Referee::new(track.frames(), laps);
    let steps = (trajectory.duration_s() / 1e-3).ceil() as usize;
    let t0 = trajectory.samples[0].t;
    let mut a = position_of(&trajectory.samples[0].x);
    let mut t_a = t0;
    for i in 1..=steps {
        let t = t0 + trajectory.duration_s() * i as f64 / steps as f64;
        let b = position_of(&trajectory.state_at(t));
        referee.observe(t_a, a, t, b);
        (a, t_a) = (b, t);
    }
    referee
}

/// Checks that `trajectory` flies `laps` laps of `track`: the referee, fed the sampled
/// positions, must see every gate passed in order and no crash. Returns the time of the last
/// gate pass, the reference's race time. `path` names it in errors.
///
/// # Errors
/// [`ReferenceError::WrongTrack`] saying which gate was not passed.
pub fn check_flies(
    trajectory: &Trajectory,
    track: &Track,
    laps: u32,
    path: &Path,
) -> Result<f64, ReferenceError> {
    race(trajectory, track, laps, path).map(|passes| passes.last().map_or(0.0, |p| p.time_s))
}

/// The gate passes of the `laps`-lap race `trajectory` flies on `track`, in race order, once the
/// referee has seen it pass every gate without a crash: a run compares its own passes with these
/// leg by leg. `path` names it in errors.
///
/// # Errors
/// [`ReferenceError::WrongTrack`] saying which gate was not passed.
pub fn race(
    trajectory: &Trajectory,
    track: &Track,
    laps: u32,
    path: &Path,
) -> Result<Vec<GatePass>, ReferenceError> {
    let referee = judge(trajectory, track, laps);
    if referee.finished() && referee.crash().is_none() {
        return Ok(referee.passes().to_vec());
    }
    let message = match referee.crash() {
        Some(crash) => format!("the trajectory crashes: {crash}"),
        None => format!(
            "it passes {} of the {} gates in order; gate {} is never passed",
            referee.passes().len(),
            track.gates.len() * laps as usize,
            referee.target()
        ),
    };
    Err(ReferenceError::WrongTrack {
        path: path.to_path_buf(),
        track: track.name.clone(),
        laps,
        message,
    })
}
