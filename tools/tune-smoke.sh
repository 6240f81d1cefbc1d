#!/usr/bin/env bash
# CI check of tools/tune.py, end to end: two workers at once on one journal file (as on a
# cluster, where they share it on NFS), two trials each of tools/space/smoke.toml (one lap
# of the circle, seed 1); then the journal must hold four complete trials, `tune.py best`
# must write the best settings, and `fly --config` must fly them to the finish.
# Installs tools/requirements.txt into target/tune-venv when python3 has no Optuna.
# Usage: tools/tune-smoke.sh (binary: $MPPI_RACING_BIN, default target/release/mppi-racing)
set -euo pipefail
cd "$(dirname "$0")/.."

fail() {
    echo "tune-smoke: FAIL: $*" >&2
    exit 1
}

bin=${MPPI_RACING_BIN:-target/release/mppi-racing}
[ -x "$bin" ] || fail "no binary at $bin (cargo build --release, or set MPPI_RACING_BIN)"

python=python3
if ! python3 -c "import optuna, cmaes" 2>/dev/null; then
    venv=target/tune-venv
    if ! "$venv/bin/python" -c "import optuna, cmaes" 2>/dev/null; then
        echo "tune-smoke: installing tools/requirements.txt into $venv"
        python3 -m venv "$venv" || fail "python3 -m venv $venv failed"
        "$venv/bin/pip" install --quiet --disable-pip-version-check -r tools/requirements.txt ||
            fail "pip install -r tools/requirements.txt failed"
    fi
    python=$venv/bin/python
fi

tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
journal=$tmp/smoke.journal

# Both at once, each with its own sampler seed (with one seed they would sample alike).
pids=()
for worker in 1 2; do
    "$python" tools/tune.py run --space tools/space/smoke.toml --storage "$journal" \
        --study smoke --trials 2 --seed "$worker" --binary "$bin" \
        >"$tmp/worker$worker.log" 2>&1 &
    pids+=($!)
done
for worker in 1 2; do
    if ! wait "${pids[worker - 1]}"; then
        cat "$tmp/worker$worker.log" >&2
        fail "worker $worker failed (its log is above)"
    fi
done

complete=$("$python" - "$journal" <<'EOF'
import sys

import optuna
from optuna.storages import JournalStorage
from optuna.storages.journal import JournalFileBackend

storage = JournalStorage(JournalFileBackend(sys.argv[1]))
study = optuna.load_study(study_name="smoke", storage=storage)
print(sum(t.state == optuna.trial.TrialState.COMPLETE for t in study.trials))
EOF
) || fail "could not read the journal $journal"
[ "$complete" = 4 ] || fail "the journal holds $complete complete trials, not 4"

"$python" tools/tune.py best --storage "$journal" --study smoke --best-out "$tmp/best.ron" \
    >"$tmp/best.log" 2>&1 || { cat "$tmp/best.log" >&2; fail "tune.py best failed"; }
[ -s "$tmp/best.ron" ] || fail "tune.py best wrote no settings file"

report=$("$bin" fly --config "$tmp/best.ron" --track circle --laps 1 --backend cpu --json \
    --quiet) || { cat "$tmp/best.ron" >&2; fail "fly --config best.ron failed (above)"; }
finished=$("$python" -c 'import json, sys; print(json.load(sys.stdin)["finished"])' \
    <<<"$report") || fail "fly --config printed no JSON report"
[ "$finished" = True ] || { cat "$tmp/best.ron" >&2; fail "best.ron (above) did not finish"; }

cat "$tmp/best.log"
echo "tune-smoke: ok (2 workers, 4 trials, best settings flown to the finish)"
