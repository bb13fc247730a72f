#!/usr/bin/env bash
# The GPU's training options against the CPU's on the bundled scene
# (assets/scene): 200 steps of `ngp train` per option on each device, same
# seed and rays per step, printing both loss curves (every 10th step as the
# CLI logs it) and the closing test view's PSNR. On a software adapter
# (lavapipe) this checks that the curves follow each other, not speed.
#   bench/gpu_options.sh [OUT_DIR]      (NGP=path/to/ngp to pick a binary)
set -euo pipefail
cd "$(dirname "$0")/.."
NGP=${NGP:-target/release/ngp}
out=${1:-/tmp/ngp-gpu-options}
mkdir -p "$out"
options=(
  "occupancy|"
  "uniform|--sampler uniform --samples 64"
  "contract|--sampler uniform --samples 64 --contract"
  "distortion|--distortion 0.01"
  "dense|--encoding dense --max-resolution 128"
  "ema|--ema 0.95"
)
for o in "${options[@]}"; do
  name=${o%%|*}
  flags=${o#*|}
  for dev in cpu gpu; do
    # shellcheck disable=SC2086
    "$NGP" train assets/scene --out "$out/$name-$dev" --steps 200 --rays-per-step 1024 --seed 7 \
      --snapshot-every 0 --device "$dev" $flags > "$out/$name-$dev.log" 2>&1 || echo "$name on $dev failed: see $out/$name-$dev.log"
  done
  echo "== $name ($flags)"
  for dev in cpu gpu; do
    curve=$(grep -E '^step +[0-9]+ +loss' "$out/$name-$dev.log" | awk '{printf "%s:%s ", $2, $4}')
    view=$(grep -oE '\): PSNR [0-9.]+ dB' "$out/$name-$dev.log" | head -1 || true)
    echo "$dev  $curve  closing view$view"
  done
done
