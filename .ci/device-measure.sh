#!/usr/bin/env bash
# The hardware-GPU figures in one short run (issues 3 and 6), for a session that is lent a GPU
# machine with little device time: the solver iteration at every size on the GPU and the CPU
# backends, the kernels split at M = 8192, the three tracks flown on the GPU backend, and the
# window's frame time headless. Everything goes to $OUT (one JSON object per line in
# gpu.jsonl, the console in log.txt, a screenshot).
#
# The device machine has no network and maybe no Rust toolchain, so the binary travels, built
# and stripped here (27 MB), with the Vulkan loader's packages (see the device tool's README):
#
#   cargo build --release --locked
#   mkdir -p .device && cp target/release/mppi-racing .device/ && strip .device/mppi-racing
#   grep -qx '/.device/' .git/info/exclude || echo /.device/ >> .git/info/exclude
#
# then run `.ci/device-measure.sh` there with `carry: [".device", ".gl"]` and a timeout of
# about 400 s (the script itself stays within about 5 minutes).
set -uo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-/tmp/device-out}
mkdir -p "$OUT"
exec > >(tee "$OUT/log.txt") 2>&1

for f in .gl/*.deb; do [ -e "$f" ] && dpkg -x "$f" /; done
ldconfig 2>/dev/null
if [ -e /usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json ]; then
    export VK_DRIVER_FILES=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
fi
BIN=${BIN:-.device/mppi-racing}
if [ ! -x "$BIN" ]; then
    echo "no $BIN: build it here first (see the top of this script)" >&2
    exit 2
fi
nvidia-smi -L 2>/dev/null || true
nproc

# Each command is bounded: a hang costs its timeout, not the lease.
run() {
    local limit=$1
    shift
    echo "== $*" >&2
    timeout "$limit" "$BIN" "$@"
}
json() {
    run "$@" --json | tail -n 1 >> "$OUT/gpu.jsonl"
}

for m in 1024 2048 8192 32768; do
    json 60 bench-solver --backend gpu --samples "$m" --horizon 20 --iters 1000
done
json 60 bench-solver --backend gpu --samples 8192 --horizon 20 --iters 1000 --kernels
for m in 8192 32768; do
    json 60 bench-solver --backend cpu --samples "$m" --horizon 20 --iters 300
done
for track in circle figure8 split_s; do
    json 60 fly --backend gpu --track "$track" --objective gate --quiet
done
json 60 fly --backend gpu --track circle --objective contouring --quiet
run 90 gui --track split_s --screenshot "$OUT/window-split_s.png" --window --frames 300
echo "== done"
