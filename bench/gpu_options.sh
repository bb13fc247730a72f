#!/usr/bin/env bash
# The GPU's training options against the CPU's on the bundled scene
# (assets/scene; the SDF rows on assets/knot.obj): STEPS (default 200) steps of `ngp train` per option on
# each device, same seed, a small field (8 levels, T = 2^15) and 4096
# samples per step so that a software adapter (lavapipe, about 1 s per
# step here) finishes, printing both loss curves (as the CLI logs them,
# every STEPS/20 steps) and the closing test view's PSNR. On lavapipe this
# checks that the curves follow each other, not speed.
#   bench/gpu_options.sh [OUT_DIR]   (NGP=path/to/ngp, STEPS=N, OPTIONS="uniform contract ...")
set -euo pipefail
cd "$(dirname "$0")/.."
NGP=${NGP:-target/release/ngp}
out=${1:-/tmp/ngp-gpu-options}
mkdir -p "$out"
steps=${STEPS:-200}
small="$out/small_field.json"
echo '{"encoding": {"otype": "HashGrid", "n_levels": 8, "n_features_per_level": 2, "log2_hashmap_size": 15, "base_resolution": 16, "per_level_scale": 1.5}}' > "$small"
# name|flags, or name|flags|input for another input than the bundled scene.
options=(
  "occupancy|"
  "uniform|--sampler uniform --samples 16"
  "contract|--sampler uniform --samples 16 --contract --distortion 0.01"
  "distortion|--distortion 0.01"
  "dense|--encoding dense --max-resolution 64"
  "ema|--ema 0.95"
  "proposal|--sampler proposal --samples 16,16"
  "single|--network single"
  "sdf||assets/knot.obj"
  "sdf-eikonal|--eikonal 0.1|assets/knot.obj"
)
for o in "${options[@]}"; do
  name=${o%%|*}
  rest=${o#*|}
  flags=${rest%%|*}
  input=assets/scene
  if [[ $rest == *"|"* ]]; then input=${rest#*|}; fi
  if [ -n "${OPTIONS:-}" ] && [[ " $OPTIONS " != *" $name "* ]]; then continue; fi
  for dev in cpu gpu; do
    # shellcheck disable=SC2086
    "$NGP" train "$input" --out "$out/$name-$dev" --steps "$steps" --batch 4096 --seed 7 \
      --config "$small" --snapshot-every 0 --device "$dev" $flags > "$out/$name-$dev.log" 2>&1 || echo "$name on $dev failed: see $out/$name-$dev.log"
  done
  echo "== $name ($flags)"
  for dev in cpu gpu; do
    curve=$(grep -E '^step +[0-9]+ +loss' "$out/$name-$dev.log" | awk '{printf "%s:%s ", $2, $4}')
    # The closing test view's PSNR (NeRF) or the closing IoU (SDF).
    view=$(grep -oE '\): PSNR [0-9.]+ dB|IoU [0-9.]+ on' "$out/$name-$dev.log" | head -1 || true)
    echo "$dev  $curve  closing: $view"
  done
done
