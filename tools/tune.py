#!/usr/bin/env python3
"""Tune `mppi-racing fly`'s settings with Optuna.

This is the driver for automatic tuning: it asks Optuna for a setting of the knobs
named in a search-space file, flies it with the `mppi-racing` binary on every track and
seed of the file's evaluation set, scores it and hands the score back. Several of these
processes may work on one study at once (on one machine or many) through a shared
journal file or a database; each runs its own `--trials`. The best setting so far is
written as a `fly --config` settings file (RON).

    tools/tune.py run --space tools/space/gate_progress.toml --storage tune.journal \
        --trials 40 --best-out best.ron
    tools/tune.py best --storage tune.journal --study gate_progress --best-out best.ron

The space file (TOML) has three tables; keys are `fly` flag names, with `_` or `-`:

    [evaluation]                        # how a setting is flown and scored
    tracks = ["circle", "figure8"]      # required
    seeds = [1, 2, 3]                   # required
    laps = 3                            # optional (default: the track's own)
    fly_args = ["--samples", "4096"]    # optional: more flags, not in --best-out
    penalty = 1.0                       # optional: added per bad run

    [fixed]                             # flags held constant (in --best-out, so
                                        # only keys a settings file takes)
    objective = "gate"

    [knobs]                             # the flags Optuna varies
    lambda = { low = 0.25, high = 4.0, log = true }  # float bounds: continuous
    lookahead_gates = { low = 1, high = 4 }          # int bounds: integer (`step`)
    progress = { choices = ["squared", "linear"] }   # categorical

The TOML type of a value is the type it gets: write `25.0`, not `25`, for a float flag.
A string that reads as an enum value (`same-step`, `gate`) goes to the settings file as
a snake_case identifier (`same_step`); any other string (a path) as a quoted string.

The objective (minimised) is the mean time ratio (flight time / reference time) over the
runs that finished, plus `penalty` for each run that crashed, missed a gate or did not
finish; a trial in which no run finished scores `penalty × (runs + 1)`. Exit status: 2
for bad input (a broken space file, an unknown study, a flag `fly` rejects), 1 for any
other failure.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import statistics
import subprocess
import sys
import tempfile
import tomllib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import optuna
from optuna.distributions import BaseDistribution, FloatDistribution
from optuna.storages import JournalStorage, RDBStorage
from optuna.storages.journal import JournalFileBackend

REPO = Path(__file__).resolve().parent.parent
DEFAULT_BINARY = REPO / "target" / "release" / "mppi-racing"

# The tuner sets these itself on every run; a space file that names them is broken.
RESERVED_FLAGS = {"track", "laps", "seed", "backend", "json", "quiet", "config"}

# Strings of this form are enum values (`same-step`), written to RON as identifiers.
ENUM_VALUE = re.compile(r"[a-z][a-z0-9]*(?:[-_][a-z0-9]+)*")

# The study keeps its space under this user attribute, so that `best` needs no space
# file and a worker started with another space file is refused instead of mixing two
# searches.
SPACE_ATTR = "space"


class BadInput(Exception):
    """A mistake in what the user gave: exit status 2."""


class RunFailed(Exception):
    """`fly` failed for a reason other than bad input: exit status 1."""


@dataclass
class Space:
    """A parsed search-space file: knobs, fixed flags and the evaluation set-up."""

    knobs: dict[str, dict[str, Any]]
    fixed: dict[str, Any]
    tracks: list[str]
    seeds: list[int]
    laps: int | None = None
    fly_args: list[str] = field(default_factory=list)
    penalty: float = 1.0


def flag_key(name: str) -> str:
    """The settings-file key of a `fly` flag name (`q-near` → `q_near`)."""
    return name.replace("-", "_")


def load_space(path: Path) -> Space:
    """Read and check a search-space file; `BadInput` names the file and the key."""

    def bad(key: str, message: str) -> BadInput:
        return BadInput(f"{path}: {key}: {message}")

    try:
        with open(path, "rb") as f:
            doc = tomllib.load(f)
    except OSError as e:
        raise BadInput(f"{path}: {e.strerror}") from e
    except tomllib.TOMLDecodeError as e:
        raise BadInput(f"{path}: {e}") from e

    for table in doc:
        if table not in ("evaluation", "fixed", "knobs"):
            raise bad(table, "unknown table (expected evaluation, fixed, knobs)")
    evaluation = doc.get("evaluation", {})
    for key in evaluation:
        if key not in ("tracks", "seeds", "laps", "fly_args", "penalty"):
            raise bad(f"evaluation.{key}", "unknown key")

    def typed_list(key: str, kind: type) -> list:
        value = evaluation.get(key)
        if not isinstance(value, list) or not all(type(v) is kind for v in value):
            raise bad(f"evaluation.{key}", f"must be a list of {kind.__name__}")
        return value

    tracks = typed_list("tracks", str)
    seeds = typed_list("seeds", int)
    if not tracks or not seeds:
        raise bad("evaluation", "tracks and seeds must not be empty")
    fly_args = typed_list("fly_args", str) if "fly_args" in evaluation else []
    laps = evaluation.get("laps")
    if laps is not None and (type(laps) is not int or laps < 1):
        raise bad("evaluation.laps", "must be a positive integer")
    penalty = evaluation.get("penalty", 1.0)
    if type(penalty) not in (int, float) or penalty < 0:
        raise bad("evaluation.penalty", "must be a number ≥ 0")

    fixed: dict[str, Any] = {}
    for name, value in doc.get("fixed", {}).items():
        key = flag_key(name)
        if key in RESERVED_FLAGS:
            raise bad(f"fixed.{name}", "is set by the tuner (use [evaluation])")
        if not isinstance(value, (bool, int, float, str)):
            raise bad(f"fixed.{name}", "must be a string, number or boolean")
        fixed[key] = value

    knobs: dict[str, dict[str, Any]] = {}
    for name, spec in doc.get("knobs", {}).items():
        key = flag_key(name)
        where = f"knobs.{name}"
        if key in RESERVED_FLAGS:
            raise bad(where, "is set by the tuner (use [evaluation])")
        if key in fixed:
            raise bad(where, "is also in [fixed]")
        if not isinstance(spec, dict):
            raise bad(where, "must be a table: {low, high, log?, step?} or {choices}")
        knobs[key] = check_knob(spec, lambda message: bad(where, message))
    if not knobs:
        raise bad("knobs", "no knobs to tune")
    return Space(knobs, fixed, tracks, seeds, laps, fly_args, float(penalty))


def check_knob(spec: dict[str, Any], bad: Callable[[str], BadInput]) -> dict[str, Any]:
    """Check one knob's table; return it with its `kind`: float, int or categorical."""
    if "choices" in spec:
        choices = spec["choices"]
        if set(spec) != {"choices"}:
            raise bad("a categorical knob takes only `choices`")
        if not isinstance(choices, list) or not choices:
            raise bad("choices must be a non-empty list")
        if not all(isinstance(c, (bool, int, float, str)) for c in choices):
            raise bad("choices must be strings, numbers or booleans")
        return {"kind": "categorical", "choices": choices}
    unknown = set(spec) - {"low", "high", "log", "step"}
    if unknown:
        raise bad(f"unknown key {sorted(unknown)[0]!r}")
    low, high = spec.get("low"), spec.get("high")
    if type(low) not in (int, float) or type(high) not in (int, float):
        raise bad("low and high must be numbers")
    if not low < high:
        raise bad("low must be below high")
    log, step = spec.get("log", False), spec.get("step")
    if type(log) is not bool:
        raise bad("log must be true or false")
    if log and step is not None:
        raise bad("log and step cannot go together")
    if log and low <= 0:
        raise bad("a log range needs low > 0")
    # Integer bounds make an integer knob: that is how TOML tells `3` from `3.0`.
    kind = "int" if type(low) is int and type(high) is int else "float"
    if step is not None and (type(step) not in (int, float) or step <= 0):
        raise bad("step must be a positive number")
    if kind == "int" and step is not None and type(step) is not int:
        raise bad("an integer knob needs an integer step")
    return {"kind": kind, "low": low, "high": high, "log": log, "step": step}


def suggest(trial: optuna.Trial, name: str, knob: dict[str, Any]) -> Any:
    """Ask the trial for a value of one knob."""
    if knob["kind"] == "categorical":
        return trial.suggest_categorical(name, knob["choices"])
    if knob["kind"] == "int":
        step = knob["step"] or 1
        return trial.suggest_int(
            name, knob["low"], knob["high"], step=step, log=knob["log"]
        )
    return trial.suggest_float(
        name,
        float(knob["low"]),
        float(knob["high"]),
        step=knob["step"],
        log=knob["log"],
    )


def cli_args(settings: dict[str, Any]) -> list[str]:
    """`fly` flags for settings: `--name value`, or `--name` alone for `true`."""
    args = []
    for key, value in settings.items():
        flag = "--" + key.replace("_", "-")
        if value is True:
            args.append(flag)
        elif value is not False:
            args += [flag, repr(value) if isinstance(value, float) else str(value)]
    return args


def fly(
    binary: Path,
    space: Space,
    settings: dict[str, Any],
    track: str,
    seed: int,
    timeout: float,
) -> dict[str, Any] | None:
    """Fly one race; return its JSON report, or None when it ran past the timeout.

    Exit status 2 from `fly` means it refused the flags (a knob out of its range, a flag
    it does not know): a broken space file, raised as `BadInput` so that the study stops
    loudly instead of scoring the refusal as a bad setting.
    """
    command = [str(binary), "fly", "--track", track, "--seed", str(seed)]
    command += ["--backend", "cpu", "--json", "--quiet"]
    if space.laps is not None:
        command += ["--laps", str(space.laps)]
    command += space.fly_args + cli_args(settings)
    try:
        done = subprocess.run(command, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return None
    if done.returncode == 2:
        flags = " ".join(command[2:])
        raise BadInput(f"fly refused {flags}\n{done.stderr.strip()}")
    if done.returncode != 0:
        where = f"{track}, seed {seed}"
        raise RunFailed(
            f"fly exited with {done.returncode} on {where}:\n{done.stderr.strip()}"
        )
    try:
        return json.loads(done.stdout)
    except json.JSONDecodeError as e:
        raise RunFailed(
            f"fly printed no JSON report on {track}, seed {seed}: {e}"
        ) from e


class Tally:
    """What a trial's runs have scored so far."""

    def __init__(self, tracks: list[str], penalty: float) -> None:
        self.penalty = penalty
        self.runs = 0
        self.ratios: dict[str, list[float]] = {track: [] for track in tracks}
        self.failures: list[str] = []

    def add(self, track: str, seed: int, report: dict[str, Any] | None) -> None:
        """Count one run's report (None: it ran past the timeout)."""
        self.runs += 1
        if report is None:
            self.failures.append(f"{track} seed {seed}: past --run-timeout")
            return
        if report["finished"]:
            if report["time_ratio"] is None:
                raise BadInput(f"{track} has no reference: no time ratio to score")
            self.ratios[track].append(report["time_ratio"])
        if not report["finished"] or report["crashed"] or report["gates_missed"]:
            missed = report["gates_missed"]
            self.failures.append(
                f"{track} seed {seed}: {report['end']}, {missed} missed"
            )

    def value(self) -> float:
        """The objective: mean ratio of the finished runs plus a penalty per bad run."""
        ratios = [r for track in self.ratios.values() for r in track]
        if not ratios:
            return self.penalty * (self.runs + 1)
        return statistics.fmean(ratios) + self.penalty * len(self.failures)

    def summary(self) -> dict[str, Any]:
        """The trial's user attributes: what finished, how fast, what went wrong."""
        ratios = [r for track in self.ratios.values() for r in track]
        return {
            "runs": self.runs,
            "finished": len(ratios),
            "mean_ratio": statistics.fmean(ratios) if ratios else None,
            "track_median_ratio": {
                track: statistics.median(r) if r else None
                for track, r in self.ratios.items()
            },
            "failures": self.failures,
        }


def make_objective(
    space: Space, binary: Path, jobs: int, timeout: float
) -> Callable[[optuna.Trial], float]:
    """The function Optuna minimises: fly every track × seed and score the outcome."""
    runs = [(track, seed) for track in space.tracks for seed in space.seeds]

    def objective(trial: optuna.Trial) -> float:
        settings = dict(space.fixed)
        for name, knob in space.knobs.items():
            settings[name] = suggest(trial, name, knob)
        tally = Tally(space.tracks, space.penalty)
        with ThreadPoolExecutor(max_workers=jobs) as pool:
            futures = [
                pool.submit(fly, binary, space, settings, track, seed, timeout)
                for track, seed in runs
            ]
            # Results are taken in submission order, so step i is the same run in every
            # trial and a pruner compares like with like.
            try:
                for step, ((track, seed), future) in enumerate(zip(runs, futures)):
                    tally.add(track, seed, future.result())
                    trial.report(tally.value(), step)
                    if trial.should_prune():
                        raise optuna.TrialPruned()
            except BaseException:
                # Drop the runs not started yet; the pool waits for those under way.
                pool.shutdown(cancel_futures=True)
                raise
        for key, value in tally.summary().items():
            trial.set_user_attr(key, value)
        return tally.value()

    return objective


class ContinuousCmaEsSampler(optuna.samplers.CmaEsSampler):
    """CMA-ES over the continuous knobs only.

    Optuna's CMA-ES also takes integer knobs, rounding a continuous search; for a knob
    of a few values (`lookahead_gates` 1–4) TPE, its independent sampler here, models
    each value better.
    """

    def infer_relative_search_space(
        self, study: optuna.Study, trial: optuna.trial.FrozenTrial
    ) -> dict[str, BaseDistribution]:
        """The knobs CMA-ES samples: floats without a step."""
        space = super().infer_relative_search_space(study, trial)
        return {
            name: d
            for name, d in space.items()
            if isinstance(d, FloatDistribution) and d.step is None
        }


def make_sampler(kind: str, seed: int | None) -> optuna.samplers.BaseSampler:
    """CMA-ES for the continuous knobs, TPE for the rest (`cmaes`); or TPE for all."""
    # TPE's constant liar counts trials still running in other workers as bad ones, so
    # that parallel workers spread out instead of all sampling the same promising point.
    tpe = optuna.samplers.TPESampler(
        seed=seed, multivariate=kind == "tpe", constant_liar=True
    )
    if kind == "tpe":
        return tpe
    return ContinuousCmaEsSampler(
        seed=seed, independent_sampler=tpe, warn_independent_sampling=False
    )


def open_storage(spec: str) -> optuna.storages.BaseStorage:
    """A database for a URL (`sqlite:///x.db`, `postgresql://…`), else a journal."""
    if "://" in spec:
        return RDBStorage(spec)
    try:
        return JournalStorage(JournalFileBackend(spec))
    except OSError as e:
        raise BadInput(f"journal {spec}: {e.strerror}") from e


def space_record(space: Space) -> dict[str, Any]:
    """The space as the study keeps it (JSON, which tells `3` from `3.0` like TOML)."""
    return json.loads(json.dumps(asdict(space)))


def load_study(storage: str, name: str) -> optuna.Study:
    """An existing study, or `BadInput` naming the ones the storage has."""
    try:
        return optuna.load_study(study_name=name, storage=open_storage(storage))
    except KeyError as e:
        names = ", ".join(optuna.get_all_study_names(open_storage(storage))) or "none"
        raise BadInput(f"no study {name!r} in {storage} (studies: {names})") from e


def ron_value(value: Any) -> str:
    """A value in RON: floats with a decimal point, enum values as identifiers."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise BadInput(f"{value} has no RON form")
        text = repr(value)
        if "." in text:
            return text
        mantissa, _, exponent = text.partition("e")
        return f"{mantissa}.0" + (f"e{exponent}" if exponent else "")
    if ENUM_VALUE.fullmatch(value):
        return value.replace("-", "_")
    return json.dumps(value, ensure_ascii=False)


def best_settings(
    study: optuna.Study,
) -> tuple[optuna.trial.FrozenTrial, dict[str, Any]]:
    """The best trial and its settings: the fixed flags, then the knobs in order."""
    try:
        best = study.best_trial
    except ValueError as e:
        raise RunFailed(f"study {study.study_name!r} has no complete trial") from e
    record = study.user_attrs.get(SPACE_ATTR)
    if record is None:
        raise BadInput(f"study {study.study_name!r} was not made by tools/tune.py")
    settings = dict(record["fixed"])
    settings.update({name: best.params[name] for name in record["knobs"]})
    return best, settings


def check_best_out(path: Path | None) -> None:
    """Refuse a --best-out in a missing directory before any trial is flown."""
    if path is not None and not path.resolve().parent.is_dir():
        raise BadInput(f"--best-out {path}: no directory {path.resolve().parent}")


def write_best(study: optuna.Study, path: Path) -> None:
    """Write the best settings as a `fly --config` RON file, atomically."""
    best, settings = best_settings(study)
    lines = [
        f"// tools/tune.py: the best of study {study.study_name!r},"
        f" trial {best.number}, value {best.value:.6g}",
        "(",
        *(f"    {key}: {ron_value(value)}," for key, value in settings.items()),
        ")",
    ]
    path = path.resolve()
    # A temporary file in the same directory, then a rename: no reader sees half a file.
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write("\n".join(lines) + "\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise
    print(f"wrote {path}")


def summarise(study: optuna.Study) -> None:
    """Print the study's trial counts and its best trial."""
    states = [t.state.name.lower() for t in study.get_trials(deepcopy=False)]
    counts = ", ".join(f"{states.count(s)} {s}" for s in sorted(set(states)))
    print(f"study {study.study_name!r}: {len(states)} trials ({counts or 'none'})")
    try:
        best = study.best_trial
    except ValueError:
        print("no complete trial yet")
        return
    attrs = best.user_attrs
    print(
        f"best: trial {best.number}, value {best.value:.6g}"
        f" ({attrs['finished']}/{attrs['runs']} runs finished,"
        f" mean time ratio {format_ratio(attrs['mean_ratio'])})"
    )
    medians = attrs["track_median_ratio"].items()
    print(
        "  median time ratio:", ", ".join(f"{t} {format_ratio(r)}" for t, r in medians)
    )
    print("  bad runs:", "; ".join(attrs["failures"]) or "none")
    for name, value in best.params.items():
        print(f"  {name} = {value}")


def format_ratio(ratio: float | None) -> str:
    """A time ratio to four decimals, or `-` where no run finished."""
    return "-" if ratio is None else f"{ratio:.4f}"


def run(args: argparse.Namespace) -> None:
    """`run`: add trials to a study (creating it if need be), then summarise it."""
    space = load_space(args.space)
    binary = args.binary.resolve()
    if not os.access(binary, os.X_OK):
        raise BadInput(f"no executable at {binary} (build it, or give --binary)")
    if args.jobs < 1 or args.trials < 0 or args.run_timeout <= 0:
        raise BadInput("--jobs must be ≥ 1, --trials ≥ 0 and --run-timeout > 0")
    check_best_out(args.best_out)
    pruner = optuna.pruners.MedianPruner() if args.prune else optuna.pruners.NopPruner()
    study = optuna.create_study(
        storage=open_storage(args.storage),
        study_name=args.study or args.space.stem,
        sampler=make_sampler(args.sampler, args.seed),
        pruner=pruner,
        direction="minimize",
        load_if_exists=True,
    )
    record = space_record(space)
    kept = study.user_attrs.get(SPACE_ATTR)
    if kept is None:
        study.set_user_attr(SPACE_ATTR, record)
    elif kept != record:
        name = study.study_name
        raise BadInput(
            f"study {name!r} was started with another space than {args.space}"
        )
    objective = make_objective(space, binary, args.jobs, args.run_timeout)
    study.optimize(objective, n_trials=args.trials)
    summarise(study)
    if args.best_out:
        write_best(study, args.best_out)


def best(args: argparse.Namespace) -> None:
    """`best`: summarise a study and write its best settings, flying nothing."""
    check_best_out(args.best_out)
    study = load_study(args.storage, args.study)
    summarise(study)
    if args.best_out:
        write_best(study, args.best_out)


def parse_args(argv: list[str]) -> argparse.Namespace:
    """The command line: `run` adds trials, `best` reads the results."""
    parser = argparse.ArgumentParser(
        prog="tools/tune.py", description="Tune mppi-racing fly's settings with Optuna."
    )
    commands = parser.add_subparsers(dest="command", required=True)

    def storage_args(p: argparse.ArgumentParser) -> None:
        p.add_argument(
            "--storage",
            required=True,
            help="journal file shared by the workers (on NFS for a cluster), or a"
            " database URL (sqlite:///tune.db, postgresql://user@host/db)",
        )
        p.add_argument(
            "--best-out", type=Path, help="write the best settings here (RON)"
        )

    p = commands.add_parser(
        "run", help="run trials (several processes may share a study)"
    )
    p.add_argument("--space", type=Path, required=True, help="search-space file (TOML)")
    storage_args(p)
    p.add_argument("--study", help="study name (default: the space file's stem)")
    p.add_argument(
        "--trials", type=int, default=20, help="trials this process runs (20)"
    )
    p.add_argument(
        "--jobs", type=int, default=1, help="fly runs at once within a trial (1)"
    )
    p.add_argument(
        "--binary",
        type=Path,
        default=DEFAULT_BINARY,
        help="mppi-racing binary (target/release)",
    )
    p.add_argument(
        "--sampler",
        choices=["cmaes", "tpe"],
        default="cmaes",
        help="cmaes: CMA-ES for the continuous knobs, TPE for the rest (default);"
        " tpe: TPE for all",
    )
    p.add_argument(
        "--seed",
        type=int,
        help="sampler seed (give each worker its own, or they repeat)",
    )
    p.add_argument(
        "--run-timeout",
        type=float,
        default=300.0,
        help="seconds one fly may take; a run past it counts as not finished (300)",
    )
    p.add_argument(
        "--prune", action="store_true", help="prune trials behind the median"
    )
    p.set_defaults(func=run)

    p = commands.add_parser(
        "best", help="summarise a study and write its best settings"
    )
    storage_args(p)
    p.add_argument("--study", required=True, help="study name")
    p.set_defaults(func=best)
    return parser.parse_args(argv)


def main(argv: list[str]) -> int:
    """Run the command; exit status 2 for bad input, 1 for any other failure."""
    args = parse_args(argv)
    try:
        args.func(args)
    except BadInput as e:
        print(f"tune.py: error: {e}", file=sys.stderr)
        return 2
    except RunFailed as e:
        print(f"tune.py: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
