use super::file::flag_value;
use super::*;
use std::path::Path;

fn every_default() -> Vec<RaceSettings> {
    let mut all = Vec::new();
    for solver in [SolverKind::Mppi, SolverKind::Ocp] {
        for objective in ObjectiveKind::ALL {
            all.push(RaceSettings::for_objective(solver, objective));
        }
    }
    all
}

#[test]
fn a_race_written_as_knobs_reads_back_as_the_same_race() {
    let mut tuned = RaceSettings::default().with_quad(QuadParams {
        thrust_max_n: 10.0,
        ..QuadParams::default()
    });
    tuned.mppi.lambda = 2.5;
    tuned.mppi.sigma.pitch = 4.5;
    tuned.mppi.seed = 7;
    tuned.objective_params.gate.temporal_rule = TemporalRule::SameStep;
    tuned.sim.control_period_s = 0.01;
    for settings in every_default().into_iter().chain([tuned]) {
        let knobs = Knobs::from_settings(&settings);
        assert_eq!(knobs.settings().unwrap(), settings);
        let file = Knobs::parse(&knobs.to_ron(), Path::new("s.ron")).unwrap();
        assert_eq!(file, knobs, "{}", knobs.to_ron());
    }
}

#[test]
fn unset_knobs_take_the_defaults_of_their_objective() {
    let knobs = Knobs {
        objective: Some(ObjectiveKind::Tracking),
        thrust_max: Some(10.0),
        ..Knobs::default()
    };
    let settings = knobs.settings().unwrap();
    let expected = RaceSettings::for_objective(SolverKind::Mppi, ObjectiveKind::Tracking)
        .with_quad(QuadParams {
            thrust_max_n: 10.0,
            ..QuadParams::default()
        });
    assert_eq!(settings, expected);
    assert_eq!(settings.mppi.sigma, NoiseSigma::new(0.5, 0.25));
}

#[test]
fn the_flags_state_the_defaults_they_stand_for() {
    let command = Knobs::flags();
    let defaults = Knobs::from_settings(&RaceSettings::default());
    let mut checked = 0;
    for (key, value) in defaults.values() {
        let arg = command
            .get_arguments()
            .find(|a| a.get_id() == key.as_str())
            .unwrap();
        let help = arg.get_long_help().or(arg.get_help()).unwrap().to_string();
        let stated = help
            .split("[default: ")
            .nth(1)
            .and_then(|rest| rest.split(']').next())
            .unwrap_or_else(|| panic!("--{key} states no default: {help}"));
        let as_flag = flag_value(&value);
        let same = match (stated.parse::<f64>(), as_flag.parse::<f64>()) {
            (Ok(a), Ok(b)) => (a - b).abs() <= 1e-9 * b.abs().max(1.0),
            // Defaults that depend on the objective or the solver are said in words.
            (Err(_), _) if stated.contains(' ') || stated.starts_with("--") => continue,
            _ => stated == as_flag,
        };
        assert!(
            same,
            "--{key}: the help says {stated}, the default is {as_flag}"
        );
        checked += 1;
    }
    assert!(checked > 30, "{checked}");
}

#[test]
fn a_file_states_only_what_differs_and_the_command_line_wins() {
    let text =
        "// tuned\n(\n    lambda: 2.0,\n    q_near: 3.0,\n    temporal_rule: same_step,\n)\n";
    let file = Knobs::parse(text, Path::new("tuned.ron")).unwrap();
    assert_eq!(file.lambda, Some(2.0));
    assert_eq!(file.temporal_rule, Some(TemporalRule::SameStep));
    let flags = Knobs {
        lambda: Some(4.0),
        ..Knobs::default()
    };
    let merged = file.overlaid(&flags);
    assert_eq!((merged.lambda, merged.q_near), (Some(4.0), Some(3.0)));
    assert_eq!(
        merged.args(),
        [
            "--lambda",
            "4.0",
            "--q-near",
            "3.0",
            "--temporal-rule",
            "same-step"
        ]
    );
}

#[test]
fn a_bad_file_is_refused_naming_its_line_and_key() {
    let refused = |text: &str| {
        Knobs::parse(text, Path::new("bad.ron"))
            .unwrap_err()
            .to_string()
    };
    let e = refused("(\n    lambda: 1.0,\n    lamda: 2.0,\n)\n");
    assert!(e.starts_with("bad.ron:3: "), "{e}");
    assert!(e.contains("lamda"), "{e}");
    let e = refused("(\n    q_near: 1.0,\n    lambda: -1.0,\n)\n");
    assert!(e.starts_with("bad.ron:3: lambda: "), "{e}");
    assert!(e.contains("positive"), "{e}");
    let e = refused("(\n    iterations: 100,\n)\n");
    assert!(e.starts_with("bad.ron:2: iterations: "), "{e}");
    let e = refused("(\n    samples: \"many\",\n)\n");
    assert!(e.starts_with("bad.ron:2: samples: "), "{e}");
    let e = refused("(\n    thrust_max: 1.0,\n)\n");
    assert!(e.starts_with("bad.ron:2: thrust_max: "), "{e}");
    let e = refused("(\n    lookahead_gates: 65,\n)\n");
    assert!(e.starts_with("bad.ron:2: lookahead_gates: "), "{e}");
}

#[test]
fn a_report_is_a_settings_file() {
    let knobs = Knobs::from_settings(&RaceSettings::default());
    let report = serde_json::json!({ "track": "circle", "settings": knobs });
    let text = serde_json::to_string_pretty(&report).unwrap();
    assert_eq!(Knobs::parse(&text, Path::new("run.json")).unwrap(), knobs);
    let e = Knobs::parse("{\"settings\": {\n\"lamda\": 1}}", Path::new("run.json"))
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("run.json:2: ") && e.contains("lamda"), "{e}");
}
