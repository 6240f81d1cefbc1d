#!/usr/bin/env bash
# Prints one line per seed-1 flight of circle, figure-8 and Split-S: the track, the flight time and
# a SHA-256 of its gate passes and time series as `fly --json` prints them (all but the step's
# wall time, `solve_ms`, which no two runs share). Two builds fly the
# same races, bit for bit, when they print the same lines: run it before and after a change that
# must not change behaviour (`tools/flight-fingerprint.sh > before.txt`, then diff).
# Usage: tools/flight-fingerprint.sh [BINARY] (default: cargo run --release)
set -euo pipefail
cd "$(dirname "$0")/.."
if [ $# -ge 1 ]; then run=("$1"); else cargo build --release --quiet; run=(target/release/mppi-racing); fi
for track in circle figure8 split_s; do
    "${run[@]}" fly --track "$track" --seed 1 --backend cpu --json --quiet | python3 -c '
import hashlib, json, sys
r = json.load(sys.stdin)
r["series"].pop("solve_ms")
digest = hashlib.sha256(json.dumps([r["passes"], r["series"]], sort_keys=True).encode()).hexdigest()
print(r["track"], repr(r["flight_time_s"]), digest[:16])'
done
