//! The renderer on the shared device: `gui --screenshot` flies on the GPU backend and draws the
//! gates, the target highlighted, the drone and the fan of sampled trajectories straight from the
//! rollout buffer; and the whole window driven headless by `egui_kittest` on the same device (a
//! snapshot of a flight in progress, a slider retuning the running controller, the solver menu).
//! Runs on lavapipe in CI (`MPPI_RACING_REQUIRE_GPU=1` fails it without an adapter). After an
//! intended change of the window, `UPDATE_SNAPSHOTS=1 cargo test --release --test viewer`
//! rewrites `tests/snapshots/`.

use mppi_racing::gpu::GpuContext;
use mppi_racing::render::Camera;
use mppi_racing::track::Track;
use mppi_racing::viewer::{RaceSetup, ScreenshotRequest, screenshot};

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
        setup: RaceSetup {
            fan_stride,
            ..small(&track)
        },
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

/// The whole window headless on the shared device (`egui_kittest` on lavapipe in CI), on the
/// track's shipped quadrotor and reference.
fn window(track: &str) -> egui_kittest::Harness<'static, mppi_racing::viewer::app::RaceApp> {
    let track = Track::resolve(track).unwrap();
    let setup = RaceSetup::shipped(&track);
    window_with(track, setup)
}

/// The shipped set-up of `track` with M = 2048 samples (a quarter of the default: lavapipe).
fn small(track: &Track) -> RaceSetup {
    let mut setup = RaceSetup::shipped(track);
    setup.settings.mppi.samples = 2048;
    setup
}

/// The whole window headless on `track` with `setup`'s settings and reference, at M = 2048.
fn window_with(
    track: Track,
    setup: RaceSetup,
) -> egui_kittest::Harness<'static, mppi_racing::viewer::app::RaceApp> {
    window_sized(track, setup, [1280.0, 720.0])
}

/// [`window_with`] `size` points large (a tall one shows the whole panel: a widget scrolled out
/// of sight takes no clicks).
fn window_sized(
    track: Track,
    mut setup: RaceSetup,
    size: [f32; 2],
) -> egui_kittest::Harness<'static, mppi_racing::viewer::app::RaceApp> {
    use mppi_racing::viewer::app::{RaceApp, shared_device};
    let ctx = GpuContext::new().unwrap();
    setup.settings.mppi.samples = 2048;
    egui_kittest::Harness::builder()
        .with_size(size)
        .wgpu_setup(shared_device(&ctx))
        .build_eframe(move |_| RaceApp::new(ctx, &track, setup).unwrap())
}

/// Opens the combo box labelled `menu` and picks `item`, letting the window run a few frames for
/// the popup to open and the choice to take effect.
fn choose_in_menu(
    harness: &mut egui_kittest::Harness<'_, mppi_racing::viewer::app::RaceApp>,
    menu: &str,
    item: &str,
) {
    use egui_kittest::kittest::Queryable;
    harness
        .get_by_role_and_label(eframe::egui::accesskit::Role::ComboBox, menu)
        .click();
    harness.run_steps(3);
    harness.get_by_label(item).click();
    harness.run_steps(2);
}

/// Runs `steps` frames and checks the race clock moved: the window is still flying.
fn assert_still_flying(
    harness: &mut egui_kittest::Harness<'_, mppi_racing::viewer::app::RaceApp>,
    steps: usize,
    what: &str,
) {
    let t = harness.state().race_time_s();
    harness.run_steps(steps);
    assert!(
        harness.state().race_time_s() > t,
        "{what}: the race stopped at {t} s"
    );
}

#[test]
fn the_lap_timer_shows_how_far_behind_the_reference_the_race_is() {
    use egui_kittest::kittest::Queryable;
    if !have_gpu() {
        return;
    }
    let mut harness = window("circle");
    assert!(
        harness.query_by_label("gap (s)").is_some(),
        "the gap column"
    );
    // Fly into the second lap (the circle's laps take about 2.3 s): the lap timer's first row
    // ends at the lap's last gate, the second at the last gate passed so far.
    let track = Track::resolve("circle").unwrap();
    let gates = track.gates.len();
    for _ in 0..100 {
        if harness.state().passes().len() > gates {
            break;
        }
        harness.run_steps(5);
    }
    let app = harness.state();
    let reference = app.reference().expect("the circle's shipped reference");
    let planned =
        mppi_racing::sim::race(reference, &track, track.laps, std::path::Path::new("ref")).unwrap();
    let flown = app.passes();
    assert!(flown.len() > gates, "{} gates passed", flown.len());
    for last in [gates - 1, flown.len() - 1] {
        let gap = format!("{:+.2}", flown[last].time_s - planned[last].time_s);
        assert!(
            // Two passes may show the same gap: any one of the labels will do.
            harness.query_all_by_label(&gap).next().is_some(),
            "the gap {gap} at pass {last} in the lap timer"
        );
    }
    // Without a reference the column goes.
    let setup = RaceSetup {
        reference: None,
        ..RaceSetup::shipped(&track)
    };
    let mut bare = window_with(track, setup);
    bare.run_steps(2);
    assert!(bare.query_by_label("gap (s)").is_none());
}

#[test]
fn the_window_flies_with_the_fan_and_its_panels() {
    if !have_gpu() {
        return;
    }
    let mut harness = window("split_s");
    // One control step per frame (more run while the harness starts): 40 frames fly 0.8 s.
    harness.run_steps(40);
    let t = harness.state().race_time_s();
    assert!(t >= 0.8 - 1e-9, "race time {t}");
    // The picture itself: the fan (blue, from the rollout buffer), the target gate (green) and
    // the other gates' frames in the viewport, the panel's controls beside it.
    let image = harness.render().unwrap();
    let (w, pixels) = (image.width() as usize, image.as_raw());
    let in_viewport = |i: usize| (i / 4) % w > 320 && (i / 4) / w < 540;
    let count = |pick: &dyn Fn(i32, i32, i32) -> bool| {
        pixels
            .chunks(4)
            .enumerate()
            .filter(|(i, p)| {
                in_viewport(i * 4) && pick(i32::from(p[0]), i32::from(p[1]), i32::from(p[2]))
            })
            .count()
    };
    let fan = count(&|r, _, b| b > r + 70);
    let target = count(&|r, g, b| g > r + 80 && g > b + 40);
    assert!(fan > 500, "fan: {fan} blue pixels");
    assert!(target > 20, "target gate: {target} green pixels");
    {
        use egui_kittest::kittest::Queryable;
        for label in ["solver", "objective", "Track editor", "Record"] {
            assert!(
                harness.query_by_label(label).is_some(),
                "{label} in the panel"
            );
        }
    }
    // Against the reference picture: the timing labels and the solve-time plot change from run
    // to run. Four runs against a fresh reference on 2026-12-22 (lavapipe, Mesa 22.3, 2-core AMD
    // EPYC) differed in 1,923–4,008 of its 921,600 pixels; twice the most, 0.9 %, is allowed (a
    // missing viewport or panel differs by far more; the fan and the target gate are counted
    // above). Regenerate with `UPDATE_SNAPSHOTS=1` when the default flight changes.
    harness.snapshot_options(
        "window_split_s_flying",
        &egui_kittest::SnapshotOptions::new().max_failed_pixels(8_000),
    );
}

#[test]
fn a_gate_dragged_in_the_viewport_moves_ctrl_drag_lifts_it_alt_drag_turns_it_and_ctrl_z_undoes() {
    use eframe::egui::{Event, Modifiers, PointerButton, vec2};
    if !have_gpu() {
        return;
    }
    let mut harness = window("circle");
    harness.run_steps(2);
    // Presses on gate 0's drawn centre, moves the pointer by `by` in a few frames and lets go;
    // returns how far from the pointer the gate was drawn just before the release, pixels.
    let drag = |harness: &mut egui_kittest::Harness<'_, mppi_racing::viewer::app::RaceApp>,
                by: eframe::egui::Vec2,
                modifiers: Modifiers| {
        let at = harness.state().gate_on_screen(0).expect("gate 0 on screen");
        let button = |pos, pressed| Event::PointerButton {
            pos,
            button: PointerButton::Primary,
            pressed,
            modifiers,
        };
        harness.event(Event::ModifiersChanged(modifiers));
        harness.event(Event::PointerMoved(at));
        harness.run_steps(1);
        harness.event(button(at, true));
        harness.run_steps(1);
        for j in 1..=5 {
            let pos = at + by * (j as f32 / 5.0);
            harness.event(Event::PointerMoved(pos));
            harness.run_steps(1);
        }
        let off = harness.state().gate_on_screen(0).unwrap().distance(at + by);
        harness.event(button(at + by, false));
        harness.event(Event::ModifiersChanged(Modifiers::NONE));
        harness.run_steps(2);
        off
    };
    // The editor is closed: the drag opens it once it is over, not while the gate follows the
    // pointer (a wider panel would move the viewport under it).
    let start = harness.state().edited_gate(0).unwrap().position;
    let off = drag(&mut harness, vec2(60.0, 30.0), Modifiers::NONE);
    assert!(off < 2.0, "the gate stays under the pointer: {off} px off");
    let moved = harness.state().edited_gate(0).unwrap().position;
    assert_eq!(
        moved[2].to_bits(),
        start[2].to_bits(),
        "a drag moves the gate at its height"
    );
    let shift = (moved[0] - start[0]).hypot(moved[1] - start[1]);
    assert!(
        shift > 0.5,
        "the gate moved {shift} m: {start:?} -> {moved:?}"
    );
    drag(&mut harness, vec2(0.0, -40.0), Modifiers::COMMAND);
    let lifted = harness.state().edited_gate(0).unwrap().position;
    assert_eq!(
        [lifted[0], lifted[1]].map(f64::to_bits),
        [moved[0], moved[1]].map(f64::to_bits),
        "Ctrl-drag moves the gate up or down only"
    );
    assert!(lifted[2] > moved[2] + 0.3, "{moved:?} -> {lifted:?}");
    let yaw = harness.state().edited_gate(0).unwrap().yaw_deg;
    drag(&mut harness, vec2(40.0, 0.0), Modifiers::ALT);
    let turned = harness.state().edited_gate(0).unwrap();
    assert_eq!(
        turned.position.map(f64::to_bits),
        lifted.map(f64::to_bits),
        "Alt-drag only turns the gate"
    );
    assert!(
        (turned.yaw_deg - (yaw - 20.0)).abs() < 1.5,
        "yaw {yaw} -> {}",
        turned.yaw_deg
    );
    // Each drag is one step to undo (Ctrl+Z) and redo (Ctrl+Shift+Z).
    let gate = |harness: &egui_kittest::Harness<'_, mppi_racing::viewer::app::RaceApp>| {
        harness.state().edited_gate(0).unwrap().clone()
    };
    let turned = gate(&harness);
    harness.key_press_modifiers(Modifiers::COMMAND, eframe::egui::Key::Z);
    harness.run_steps(2);
    let undone = gate(&harness);
    assert_eq!(
        undone.yaw_deg.to_bits(),
        yaw.to_bits(),
        "undo takes the turn back"
    );
    harness.key_press_modifiers(Modifiers::COMMAND, eframe::egui::Key::Z);
    harness.run_steps(2);
    assert_eq!(
        gate(&harness).position.map(f64::to_bits),
        moved.map(f64::to_bits)
    );
    for _ in 0..2 {
        harness.key_press_modifiers(Modifiers::COMMAND | Modifiers::SHIFT, eframe::egui::Key::Z);
        harness.run_steps(2);
    }
    assert_eq!(gate(&harness), turned, "redo makes both edits again");
}

#[test]
fn a_tuning_slider_retunes_the_running_controller() {
    use eframe::egui::accesskit::Role;
    use egui_kittest::kittest::Queryable;
    if !have_gpu() {
        return;
    }
    let mut harness = window("circle");
    harness.run_steps(3);
    assert_eq!(harness.state().mppi_params().horizon, 20);
    assert!((harness.state().mppi_params().lambda - 1.0).abs() < 1e-12);
    harness
        .get_by_role_and_label(Role::Slider, "horizon K")
        .set_value_accesskit(30.0);
    harness
        .get_by_role_and_label(Role::Slider, "λ")
        .set_value_accesskit(3.0);
    assert!(harness.state().objective_params().gate.time_weight.abs() < 1e-12);
    harness
        .get_by_role_and_label(Role::Slider, "time-to-go (per s)")
        .set_value_accesskit(25.0);
    harness.run_steps(2);
    // The running controller has them at the next control step, without a restart.
    assert_eq!(harness.state().mppi_params().horizon, 30);
    assert!((harness.state().mppi_params().lambda - 3.0).abs() < 1e-9);
    assert!((harness.state().objective_params().gate.time_weight - 25.0).abs() < 1e-9);
    assert_still_flying(&mut harness, 2, "after the retune");
}

#[test]
fn the_solver_menu_switches_to_the_ocp_and_refuses_the_gate_objective() {
    use egui_kittest::kittest::Queryable;
    use mppi_racing::controller::SolverKind;
    if !have_gpu() {
        return;
    }
    let mut harness = window("circle");
    harness.run_steps(3);
    // Gate progress has no gradient: the OCP is refused, with the reason, and MPPI flies on.
    choose_in_menu(&mut harness, "solver", "OCP (SQP-RTI, CPU)");
    assert_eq!(harness.state().solver(), SolverKind::Mppi);
    assert!(
        harness
            .query_by_label_contains("cannot be solved by the OCP")
            .is_some()
    );
    // Contouring first, then the OCP: it takes over mid-race.
    choose_in_menu(&mut harness, "objective", "contouring");
    choose_in_menu(&mut harness, "solver", "OCP (SQP-RTI, CPU)");
    assert_eq!(harness.state().solver(), SolverKind::Ocp);
    assert_still_flying(&mut harness, 5, "on the OCP");
    assert!(harness.query_by_label_contains("QP solved").is_some());
    // What the Record toggle writes down names the solver that flies (it said "mppi" once).
    let settings = harness.state().settings();
    assert_eq!(settings.solver, SolverKind::Ocp);
    let track = Track::resolve("circle").unwrap();
    let metadata = mppi_racing::setup::metadata_markdown("run", &track, 3, "cpu", &settings);
    assert!(metadata.contains("| solver | ocp (cpu) |"), "{metadata}");
    assert!(
        metadata.contains("| objective | Contouring |"),
        "{metadata}"
    );
}

#[test]
fn the_backend_menu_moves_mppi_to_the_cpu_mid_race() {
    use egui_kittest::kittest::Queryable;
    if !have_gpu() {
        return;
    }
    let mut harness = window("circle");
    harness.run_steps(3);
    choose_in_menu(&mut harness, "MPPI backend", "CPU (lanes + rayon)");
    assert!(harness.query_by_label_contains("mppi on cpu").is_some());
    assert_still_flying(&mut harness, 3, "on the CPU");
}

#[test]
fn gui_screenshot_window_renders_the_panel_and_the_fan_headless() {
    if !have_gpu() {
        return;
    }
    let path = std::env::temp_dir().join(format!("mppi-window-{}.png", std::process::id()));
    let track = Track::resolve("circle").unwrap();
    mppi_racing::viewer::app::window_screenshot(&track, small(&track), 12, (960, 540), &path)
        .unwrap();
    let (w, h, pixels) = decode(&path);
    assert_eq!((w, h), (960, 540));
    // The fan's blue in the viewport, and the panel's grey on the left.
    let fan = count(&pixels, |r, _, b| b > r + 70);
    let panel = pixels
        .chunks(4)
        .enumerate()
        .filter(|(i, p)| i % 960 < 250 && p[0] == p[1] && p[1] == p[2] && (20..45).contains(&p[0]))
        .count();
    assert!(fan > 200, "fan: {fan} blue pixels");
    assert!(panel > 50_000, "panel: {panel} grey pixels");
    std::fs::remove_file(&path).ok();
}

#[test]
fn gui_flies_the_given_rotors_and_reference_and_refuses_a_foreign_one() {
    let gui = |args: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_mppi-racing"))
            .args([
                "gui",
                "--track",
                "circle",
                "--frames",
                "20",
                "--samples",
                "1024",
            ])
            .args(["--width", "320", "--height", "180"])
            .args(args)
            .output()
            .expect("binary runs")
    };
    let path = std::env::temp_dir().join(format!("mppi-gui-10n-{}.png", std::process::id()));
    let shot = path.to_str().unwrap();
    // Another track's reference is refused before anything flies, naming the file.
    let foreign = gui(&[
        "--screenshot",
        shot,
        "--objective",
        "tracking",
        "--reference",
        "tracks/split_s_ref.csv",
    ]);
    let stderr = String::from_utf8_lossy(&foreign.stderr);
    assert_eq!(foreign.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("tracks/split_s_ref.csv")
            && stderr.contains("not a reference for track 'circle'"),
        "{stderr}"
    );
    assert!(!path.exists());
    // The window refuses it the same way.
    let window = gui(&[
        "--screenshot",
        shot,
        "--window",
        "--reference",
        "tracks/split_s_ref.csv",
    ]);
    assert_eq!(window.status.code(), Some(2));
    assert!(!path.exists());
    if !have_gpu() {
        return;
    }
    // The paper's 10 N rotors tracking the reference planned for them.
    let flown = gui(&[
        "--screenshot",
        shot,
        "--objective",
        "tracking",
        "--thrust-max",
        "10",
        "--reference",
        "tracks/10n/circle_ref.csv",
    ]);
    assert!(
        flown.status.success(),
        "{}",
        String::from_utf8_lossy(&flown.stderr)
    );
    let (w, h, _) = decode(&path);
    assert_eq!((w, h), (320, 180));
    std::fs::remove_file(&path).ok();
}

#[test]
fn the_given_rotors_and_reference_stay_through_objective_solver_and_reset() {
    use egui_kittest::kittest::Queryable;
    use mppi_racing::controller::SolverKind;
    if !have_gpu() {
        return;
    }
    let track = Track::resolve("circle").unwrap();
    let strong =
        mppi_racing::reference::Trajectory::load(std::path::Path::new("tracks/10n/circle_ref.csv"))
            .unwrap();
    let duration = strong.duration_s();
    let setup = RaceSetup {
        settings: mppi_racing::setup::RaceSettings::default().with_quad(
            mppi_racing::model::QuadParams {
                thrust_max_n: 10.0,
                ..mppi_racing::model::QuadParams::default()
            },
        ),
        reference: Some(std::sync::Arc::new(strong)),
        ..RaceSetup::shipped(&track)
    };
    let mut harness = window_with(track, setup);
    harness.run_steps(3);
    choose_in_menu(&mut harness, "objective", "tracking");
    choose_in_menu(&mut harness, "solver", "OCP (SQP-RTI, CPU)");
    assert_eq!(harness.state().solver(), SolverKind::Ocp);
    harness.get_by_label("Reset").click();
    harness.run_steps(2);
    assert!(
        harness.state().race_time_s() < 0.2,
        "the race started again"
    );
    assert_still_flying(&mut harness, 5, "after the reset");
    let app = harness.state();
    assert!((app.quad().thrust_max_n - 10.0).abs() < 1e-12);
    let reference = app.reference().expect("the given reference");
    assert!((reference.duration_s() - duration).abs() < 1e-12);
}

#[test]
fn the_sampling_noise_follows_the_objective_in_the_menu() {
    use mppi_racing::objective::ObjectiveKind;
    use mppi_racing::setup::samples_by_default;
    if !have_gpu() {
        return;
    }
    let mut harness = window("circle");
    harness.run_steps(2);
    let params = |harness: &egui_kittest::Harness<'_, _>| {
        let app: &mppi_racing::viewer::app::RaceApp = harness.state();
        app.mppi_params().clone()
    };
    // Gate progress anneals four iterations over a stretched horizon; tracking samples two,
    // narrowly around its reference's inputs, on uniform steps; back on gate progress, its own.
    assert!(samples_by_default(ObjectiveKind::Gate, &params(&harness)));
    assert_eq!(params(&harness).iterations, 4);
    choose_in_menu(&mut harness, "objective", "tracking");
    let tracking = params(&harness);
    assert!(samples_by_default(ObjectiveKind::Tracking, &tracking));
    assert!(
        !tracking.grows() && tracking.iterations == 2,
        "{tracking:?}"
    );
    assert_still_flying(&mut harness, 5, "tracking");
    choose_in_menu(&mut harness, "objective", "gate");
    assert!(samples_by_default(ObjectiveKind::Gate, &params(&harness)));
}

#[test]
fn settings_tuned_in_the_window_and_saved_fly_the_same_race_with_fly_config() {
    use eframe::egui::accesskit::Role;
    use egui_kittest::kittest::Queryable;
    if !have_gpu() {
        return;
    }
    let mut harness = window("circle");
    harness.run_steps(2);
    choose_in_menu(&mut harness, "MPPI backend", "CPU (lanes + rayon)");
    assert!(harness.query_by_label_contains("unsaved").is_none());
    harness
        .get_by_role_and_label(Role::Slider, "λ")
        .set_value_accesskit(2.0);
    harness.run_steps(2);
    harness
        .get_by_role_and_label(Role::Slider, "Q_near")
        .set_value_accesskit(3.0);
    harness.run_steps(2);
    assert!(harness.query_by_label("Settings file · unsaved").is_some());
    let dir = std::env::temp_dir().join(format!("mppi-settings-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("tuned.ron");
    harness.state_mut().save_settings(&path).unwrap();
    harness.run_steps(1);
    assert!(harness.query_by_label_contains("unsaved").is_none());
    // The race flown from its start with the tuned settings, ten control steps a frame.
    harness.get_by_label("Reset").click();
    harness
        .get_by_role_and_label(Role::Slider, "control steps / frame")
        .set_value_accesskit(10.0);
    for _ in 0..400 {
        if harness.state().race_over() {
            break;
        }
        harness.run_steps(1);
    }
    assert!(harness.state().race_over(), "the window's race did not end");
    let window_time = harness.state().passes().last().unwrap().time_s;
    let fly = |args: &[&str]| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_mppi-racing"))
            .args(["fly", "--json", "--quiet"])
            .args(args)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap()
    };
    let config = path.to_str().unwrap();
    let flown = fly(&["--config", config, "--track", "circle", "--backend", "cpu"]);
    assert_eq!(flown["finished"], true);
    assert_eq!(flown["flight_time_s"].as_f64(), Some(window_time));
    assert_eq!(flown["settings"]["lambda"], 2.0);
    assert_eq!(flown["settings"]["q_near"], 3.0);
    assert_eq!(flown["settings"]["samples"], 2048);
    // Copy as command names the same race: flown, it is the same run again.
    let command = harness.state().fly_command();
    let words: Vec<&str> = command.split_whitespace().skip(2).collect();
    assert!(
        command.contains("--lambda 2.0") && command.contains("--backend cpu"),
        "{command}"
    );
    let again = fly(&words);
    assert_eq!(
        again["flight_time_s"].as_f64(),
        Some(window_time),
        "{command}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_disturbances_panel_perturbs_the_plant_and_a_push_moves_the_drone() {
    use eframe::egui::accesskit::Role;
    use egui_kittest::kittest::Queryable;
    if !have_gpu() {
        return;
    }
    let track = Track::resolve("circle").unwrap();
    let setup = RaceSetup::shipped(&track);
    let mut harness = window_sized(track, setup, [1280.0, 1900.0]);
    harness.run_steps(3);
    harness.get_by_label("Disturbances").click();
    harness.run_steps(2);
    harness
        .get_by_role_and_label(Role::Slider, "mass ×")
        .set_value_accesskit(1.2);
    harness.run_steps(2);
    harness
        .get_by_role_and_label(Role::Slider, "latency (ms)")
        .set_value_accesskit(20.0);
    harness.run_steps(2);
    let plant = harness.state().plant().clone();
    assert!((plant.mass_scale - 1.2).abs() < 1e-9, "{plant:?}");
    assert!((plant.latency_ms - 20.0).abs() < 1e-9, "{plant:?}");
    // The controller is not told: its settings keep the model, the race's plant is perturbed.
    assert!((harness.state().quad().mass_kg - 0.85).abs() < 1e-12);
    assert_eq!(harness.state().settings().sim.plant, plant);
    let speed = |h: &egui_kittest::Harness<'_, mppi_racing::viewer::app::RaceApp>| {
        let x = h.state().drone_state();
        glam::DVec3::new(x[3], x[4], x[5])
    };
    // Paused, so that only the push changes the velocity: by the slider's 3 m/s, sideways.
    harness.get_by_label("Pause").click();
    harness.run_steps(2);
    let before = speed(&harness);
    harness.get_by_label("Push").click();
    harness.run_steps(2);
    let kick = speed(&harness) - before;
    assert!(
        (kick.length() - 3.0).abs() < 1e-9,
        "the push changed the velocity by {kick}"
    );
    assert!(kick.z.abs() < 1e-12);
    harness.get_by_label("Play").click();
    assert_still_flying(&mut harness, 5, "after the push");
    // A reset keeps the plant the panel set.
    harness.get_by_label("Reset").click();
    harness.run_steps(2);
    assert_eq!(harness.state().plant(), &plant);
}
