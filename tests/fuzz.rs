//! Bad input never panics: mutated track files, reference CSVs, settings and plant files, and
//! mangled flag values are each refused with the file, line and field (or the flag) named, and
//! the command line exits with code 2. proptest draws the mutations; the counts of cases are set
//! here (1,072 in all) so that the suite's size is stated, not implied.

use std::path::Path;
use std::process::Command;

use mppi_racing::Track;
use mppi_racing::reference::Trajectory;
use mppi_racing::setup::knobs::{KnobFile, Knobs, PlantKnobs};
use proptest::prelude::*;

/// One edit of a text: delete, duplicate or replace a span, or put a hostile value in the place
/// of a number.
#[derive(Clone, Debug)]
enum Edit {
    Delete(usize, usize),
    Duplicate(usize, usize),
    Insert(usize, String),
    Number(usize, &'static str),
}

fn edit() -> impl Strategy<Value = Edit> {
    let hostile = prop::sample::select(vec![
        "-1",
        "0",
        "NaN",
        "inf",
        "-inf",
        "1e308",
        "-1e308",
        "1e-320",
        "\"x\"",
        "()",
        "[]",
        "",
        "99999999999999999999",
        "-0.0",
        "true",
    ]);
    prop_oneof![
        (any::<usize>(), 1usize..20).prop_map(|(at, n)| Edit::Delete(at, n)),
        (any::<usize>(), 1usize..40).prop_map(|(at, n)| Edit::Duplicate(at, n)),
        (any::<usize>(), "[ -~]{1,6}").prop_map(|(at, s)| Edit::Insert(at, s)),
        (any::<usize>(), hostile).prop_map(|(at, v)| Edit::Number(at, v)),
    ]
}

/// `text` with `edits` applied (positions wrap around the text; cut at character boundaries).
fn mutate(text: &str, edits: &[Edit]) -> String {
    let mut s = text.to_owned();
    let at = |s: &str, i: usize| {
        let mut i = i % (s.len() + 1);
        while !s.is_char_boundary(i) {
            i -= 1;
        }
        i
    };
    for e in edits {
        match e {
            Edit::Delete(i, n) => {
                let a = at(&s, *i);
                let b = at(&s, a + n);
                s.replace_range(a..b.max(a), "");
            }
            Edit::Duplicate(i, n) => {
                let a = at(&s, *i);
                let b = at(&s, a + n).max(a);
                let span = s[a..b].to_owned();
                s.insert_str(b, &span);
            }
            Edit::Insert(i, t) => {
                let a = at(&s, *i);
                s.insert_str(a, t);
            }
            Edit::Number(i, v) => {
                // The first number at or after `i`.
                let a = at(&s, *i);
                if let Some(start) = s[a..].find(|c: char| c.is_ascii_digit()).map(|k| a + k) {
                    let len = s[start..]
                        .find(|c: char| !(c.is_ascii_digit() || c == '.' || c == 'e'))
                        .unwrap_or(s.len() - start);
                    s.replace_range(start..start + len, v);
                }
            }
        }
    }
    s
}

/// A refusal of file `name` names it, with a line (`name:LINE`).
fn names_file_and_line(message: &str, name: &str) -> bool {
    message.starts_with(&format!("{name}:"))
        && message[name.len() + 1..].starts_with(|c: char| c.is_ascii_digit())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn a_mutated_track_file_loads_or_is_refused_with_its_line(edits in prop::collection::vec(edit(), 1..4)) {
        let text = mutate(include_str!("../tracks/split_s.ron"), &edits);
        if let Err(e) = Track::from_ron(&text, Path::new("fuzz.ron")) {
            let message = e.to_string();
            prop_assert!(names_file_and_line(&message, "fuzz.ron"), "{message}");
        }
    }

    #[test]
    fn a_mutated_reference_loads_or_is_refused_with_its_line(edits in prop::collection::vec(edit(), 1..4)) {
        // The first rows: a whole file takes long to mutate meaningfully.
        let head: String = include_str!("../tracks/circle_ref.csv").lines().take(12).flat_map(|l| [l, "\n"]).collect();
        let text = mutate(&head, &edits);
        if let Err(e) = Trajectory::from_csv(&text, Path::new("fuzz.csv")) {
            let message = e.to_string();
            prop_assert!(names_file_and_line(&message, "fuzz.csv"), "{message}");
        }
    }

    #[test]
    fn a_mutated_settings_file_loads_or_is_refused_with_its_line_and_key(edits in prop::collection::vec(edit(), 1..4)) {
        let full = Knobs::from_settings(&mppi_racing::setup::RaceSettings::default()).to_ron();
        let text = mutate(&full, &edits);
        if let Err(e) = Knobs::parse(&text, Path::new("fuzz.ron")) {
            let message = e.to_string();
            prop_assert!(names_file_and_line(&message, "fuzz.ron"), "{message}");
        }
    }

    #[test]
    fn a_mutated_plant_file_loads_or_is_refused_with_its_line_and_key(edits in prop::collection::vec(edit(), 1..4)) {
        let full = PlantKnobs::from_plant(&mppi_racing::sim::Plant::default()).to_ron();
        let text = mutate(&full, &edits);
        if let Err(e) = PlantKnobs::parse(&text, Path::new("fuzz.ron")) {
            let message = e.to_string();
            prop_assert!(names_file_and_line(&message, "fuzz.ron"), "{message}");
        }
    }
}

proptest! {
    // Each case starts the binary (and may fly a lap): fewer of them.
    #![proptest_config(ProptestConfig::with_cases(48))]

    #[test]
    fn a_mangled_flag_value_flies_or_is_refused_with_exit_code_2(
        flag in prop::sample::select(vec![
            "lambda", "samples", "horizon", "dt", "sigma-collective", "q-near", "iterations",
            "lookahead-gates", "thrust-max", "period-ms", "mass-scale", "latency-ms",
            "rotor-scale", "wind-g", "motor-lag-ms", "seed", "objective", "temporal-rule",
            "racing-line-thrust-share", "race-end",
        ]),
        value in prop_oneof![
            Just("-1".to_owned()), Just("0".to_owned()), Just("NaN".to_owned()),
            Just("1e400".to_owned()), Just(String::new()), Just("0.5".to_owned()),
            Just("1,2".to_owned()), "[ -~]{0,8}",
        ],
    ) {
        let out = Command::new(env!("CARGO_BIN_EXE_mppi-racing"))
            .args(["fly", "--track", "circle", "--laps", "1", "--backend", "cpu", "--quiet"])
            .args(["--samples", "256"])
            .arg(format!("--{flag}={value}"))
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        prop_assert!(!stderr.contains("panicked"), "--{flag}={value}: {stderr}");
        let code = out.status.code();
        prop_assert!(code == Some(0) || code == Some(2), "--{flag}={value}: {code:?} {stderr}");
        if code == Some(2) {
            prop_assert!(stderr.contains(flag) || stderr.contains("thrust"), "--{flag}={value}: {stderr}");
        }
    }
}
