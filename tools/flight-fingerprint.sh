#!/usr/bin/env bash
# Prints one line per seed-1 flight of circle, figure-8 and Split-S: the track, the flight time
# and the report's `fingerprint` (a digest of its gate passes and time series, all but the steps'
# wall times). Two builds fly the same races, bit for bit, when they print the same lines.
#
# Usage:
#   tools/flight-fingerprint.sh [BINARY]   print the lines (default: the release build)
#   tools/flight-fingerprint.sh --check    fly them with the other SIMD width than this machine's
#                                          own (`--features lanes-16` on AVX2, `lanes-8` on
#                                          AVX-512), on one thread and on two, and compare with
#                                          tests/flight-fingerprint.txt (exit 1 on a difference)
# A change that means to alter flights regenerates the committed file:
#   tools/flight-fingerprint.sh > tests/flight-fingerprint.txt   (then name the commit in it)
set -euo pipefail
cd "$(dirname "$0")/.."

print() { # BINARY [THREADS]
    for track in circle figure8 split_s; do
        RAYON_NUM_THREADS=${2:-0} "$1" fly --track "$track" --seed 1 --backend cpu --json --quiet |
            python3 -c 'import json, sys; r = json.load(sys.stdin); print(r["track"], json.dumps(r["flight_time_s"]), r["fingerprint"])'
    done
}

if [ "${1:-}" != "--check" ]; then
    if [ $# -ge 1 ]; then bin=$1; else cargo build --release --quiet; bin=target/release/mppi-racing; fi
    echo "# tools/flight-fingerprint.sh: track, flight time (s), fingerprint; seed 1, CPU backend, defaults"
    echo "# at $(git rev-parse --short HEAD 2>/dev/null || echo '?'), $(date -u +%F)"
    print "$bin"
    exit 0
fi

if grep -qw avx512f /proc/cpuinfo 2>/dev/null; then own=16 other=8; else own=8 other=16; fi
echo "flight-fingerprint: this machine computes $own lanes; building the $other-lane variant"
# Built beside the default build (the features change only this crate), then copied out, since
# cargo puts either build's binary at target/release/mppi-racing; the default build is then
# restored there for the commands after this one.
cargo build --release --locked --quiet --features "lanes-$other" --bin mppi-racing
mkdir -p target/lanes
cp target/release/mppi-racing "target/lanes/mppi-racing-$other"
cargo build --release --locked --quiet --bin mppi-racing
want=$(grep -v '^#' tests/flight-fingerprint.txt)
status=0
for threads in 1 2; do
    got=$(print "target/lanes/mppi-racing-$other" "$threads")
    if [ "$got" = "$want" ]; then
        echo "flight-fingerprint: $other lanes, $threads thread(s): the committed flights"
    else
        echo "flight-fingerprint: FAIL: $other lanes, $threads thread(s) flew other races:" >&2
        diff <(echo "$want") <(echo "$got") >&2 || true
        status=1
    fi
done
exit $status
