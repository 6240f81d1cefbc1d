//! The renderer on the shared device: `gui --screenshot` flies on the GPU backend and draws the
//! gates, the target highlighted, the drone and the fan of sampled trajectories straight from the
//! rollout buffer. Runs on lavapipe in CI (`MPPI_RACING_REQUIRE_GPU=1` fails it without an adapter).

use mppi_racing::gpu::GpuContext;
use mppi_racing::mppi::MppiParams;
use mppi_racing::render::Camera;
use mppi_racing::track::Track;
use mppi_racing::viewer::{ScreenshotRequest, screenshot};

fn have_gpu() -> bool {
    match GpuContext::new() {
        Ok(_) => true,
        Err(e) if std::env::var("MPPI_RACING_REQUIRE_GPU").as_deref() == Ok("1") => {
            panic!("MPPI_RACING_REQUIRE_GPU=1 but {e}")
        }
        Err(e) => {
            eprintln!("skipped: {e}");
            false
        }
    }
}

/// Pixels of the PNG at `path` as (width, height, RGBA bytes).
fn decode(path: &std::path::Path) -> (u32, u32, Vec<u8>) {
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut pixels = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut pixels).unwrap();
    (info.width, info.height, pixels)
}

/// Counts the pixels for which `pick(r, g, b)` holds.
fn count(pixels: &[u8], pick: impl Fn(i32, i32, i32) -> bool) -> usize {
    pixels
        .chunks(4)
        .filter(|p| pick(i32::from(p[0]), i32::from(p[1]), i32::from(p[2])))
        .count()
}

fn shoot(fan_stride: u32, name: &str) -> (u32, u32, Vec<u8>) {
    let track = Track::resolve("circle").unwrap();
    let path = std::env::temp_dir().join(format!("mppi-viewer-{}-{name}.png", std::process::id()));
    let request = ScreenshotRequest {
        frames: 25,
        width: 480,
        height: 270,
        fan_stride,
        params: MppiParams {
            samples: 2048,
            ..MppiParams::default()
        },
        objective: mppi_racing::objective::ObjectiveKind::Gate,
    };
    let report = screenshot(&track, &request, &path).unwrap();
    assert_eq!(report.frames, 25);
    decode(&path)
}

#[test]
fn a_screenshot_shows_the_gates_the_target_and_the_fan() {
    if !have_gpu() {
        return;
    }
    let (w, h, pixels) = shoot(1, "all");
    assert_eq!((w, h), (480, 270));
    // The target gate's green and the frames' near-white.
    let green = count(&pixels, |r, g, b| g > r + 80 && g > b + 40);
    let white = count(&pixels, |r, g, b| r > 170 && g > 170 && b > 170);
    assert!(green > 20, "target gate: {green} green pixels");
    assert!(white > 100, "gate frames: {white} white pixels");
    // The fan's blue, drawn from the rollout buffer: all 2048 paths cover far more pixels than
    // every 64th.
    let fan = |p: &[u8]| count(p, |r, _, b| b > r + 70);
    let (_, _, sparse) = shoot(64, "sparse");
    let (dense, thin) = (fan(&pixels), fan(&sparse));
    assert!(dense > 200, "fan: {dense} blue pixels");
    assert!(dense > 2 * thin, "all paths {dense} vs every 64th {thin}");
}

#[test]
fn the_default_camera_frames_every_gate() {
    for name in ["circle", "figure8", "split_s"] {
        let track = Track::resolve(name).unwrap();
        let view_proj = Camera::framing(&track).view_proj(16.0 / 9.0);
        for gate in &track.gates {
            let p = glam::Vec3::from(gate.position.map(|c| c as f32));
            let clip = view_proj * p.extend(1.0);
            let ndc = clip.truncate() / clip.w;
            assert!(clip.w > 0.0, "{name}: a gate behind the camera");
            assert!(
                ndc.x.abs() < 1.0 && ndc.y.abs() < 1.0,
                "{name}: gate at {ndc} off screen"
            );
        }
    }
}
