//! `gui`: the window, or with `--screenshot` a race flown and rendered offscreen to a PNG.

use std::io::Write;
use std::path::PathBuf;

use clap::Parser;

use super::CliError;
use super::args::{TrackArg, check_output, positive_usize};
use crate::setup;
use crate::setup::knobs::{KnobFile, Knobs};
use crate::track::Track;
use crate::viewer;

#[derive(Parser, Debug)]
pub(super) struct GuiArgs {
    #[command(flatten)]
    pub track: TrackArg,
    /// Render offscreen, without a window, and write the last frame to this PNG.
    #[arg(long, value_name = "FILE.png")]
    pub screenshot: Option<PathBuf>,
    /// With --screenshot: control steps to fly (one frame each) before the picture is taken.
    #[arg(long, default_value_t = 120, value_parser = positive_usize, allow_negative_numbers = true, requires = "screenshot")]
    pub frames: usize,
    /// With --screenshot: image width, pixels.
    #[arg(long, default_value_t = 1280, value_parser = clap::value_parser!(u32).range(16..=8192), requires = "screenshot")]
    pub width: u32,
    /// With --screenshot: image height, pixels.
    #[arg(long, default_value_t = 720, value_parser = clap::value_parser!(u32).range(16..=8192), requires = "screenshot")]
    pub height: u32,
    /// Draw every N-th sampled trajectory (1: all M).
    #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(u32).range(1..))]
    pub fan_stride: u32,
    /// A settings file (RON, as the window's Save settings… writes it, or a report's JSON) to
    /// start the race with; a knob's flag on the command line overrides the file.
    #[arg(long, value_name = "FILE.ron")]
    pub config: Option<PathBuf>,
    /// Reference trajectory (CSV from `plan`) for tracking and contouring (default: the track's
    /// shipped one).
    #[arg(long, value_name = "FILE.csv")]
    pub reference: Option<PathBuf>,
    /// The race's knobs, as `fly`'s (the window's panel retunes them).
    #[command(flatten)]
    pub knobs: Knobs,
    /// With --screenshot: render the whole window headless (panel, plots, the viewport with the
    /// fan); without it, the 3D view alone.
    #[arg(long, requires = "screenshot")]
    pub window: bool,
}

/// `gui`: the window, or with `--screenshot` fly, render offscreen, write the PNG, print a line.
pub(super) fn gui(args: &GuiArgs) -> Result<(), CliError> {
    let track = Track::resolve(&args.track.track).map_err(CliError::bad)?;
    let settings = Knobs::under(&args.knobs, args.config.as_deref())
        .map_err(CliError::bad)?
        .settings()
        .map_err(|e| CliError::BadInput(e.as_flag()))?;
    let reference = setup::load_reference(
        args.reference.as_deref(),
        settings.objective,
        &track,
        &args.track.track,
        track.laps,
    )?;
    let setup = viewer::RaceSetup {
        settings,
        reference: reference.map(|(r, _)| r),
        reference_file: args.reference.clone(),
        fan_stride: args.fan_stride,
    };
    let viewer_error = |e: viewer::ViewerError| match e {
        viewer::ViewerError::Input(msg) => CliError::BadInput(msg),
        other => CliError::failed(other),
    };
    let Some(screenshot) = &args.screenshot else {
        return viewer::app::run(&track, setup).map_err(viewer_error);
    };
    check_output("--screenshot", screenshot)?;
    let line = if args.window {
        let frame_ms = viewer::app::window_screenshot(
            &track,
            setup,
            args.frames,
            (args.width, args.height),
            screenshot,
        )
        .map_err(viewer_error)?;
        format!(
            "{}: the window after {} frames, {frame_ms:.1} ms per frame (mean)",
            screenshot.display(),
            args.frames
        )
    } else {
        let request = viewer::ScreenshotRequest {
            frames: args.frames,
            width: args.width,
            height: args.height,
            setup,
        };
        let report = viewer::screenshot(&track, &request, screenshot).map_err(viewer_error)?;
        format!(
            "{}: {} frames of {} on {}, {} sampled paths in the fan, {:.1} ms per frame (median)",
            screenshot.display(),
            report.frames,
            track.name,
            report.adapter,
            report.fan_paths,
            report.frame_ms_median
        )
    };
    writeln!(std::io::stdout(), "{line}").map_err(CliError::failed)
}
