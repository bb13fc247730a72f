#!/usr/bin/env bash
# The fox photos from scratch (docs/BENCHMARKS.md, "Photos to a scene"):
# `ngp process` on the 50 photos of ../shared/data/nerf/fox, the recovered
# cameras against the shipped transforms.json, and a NeRF trained from the
# recovered poses against one trained from the shipped poses on the same
# 540x960 photos, scored on the held-out photos (every 8th).
#
#   bench/process_fox.sh [OUT] [MAX_SIZE] [STEPS]     (defaults: run-fox-process 960 1000)
#
# Needs colmap (apt-get install colmap) and a release build of ngp.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-run-fox-process}
max=${2:-960}
steps=${3:-1000}
fox=../shared/data/nerf/fox
ngp=target/release/ngp
[ -x "$ngp" ] || cargo build --release -p ngp-cli
rm -rf "$out"
mkdir -p "$out"
lscpu | grep -E "Model name|CPU family|Model:" | sed 's/  */ /g'

# 1. Photos to a scene, and the capture check against the shipped cameras.
$ngp process "$fox/images" --out "$out/recovered" --max-size "$max" --quiet --json "$out/process.json"
$ngp check "$out/recovered" --against "$fox/transforms.json" --json "$out/check.json" | tail -1

# 2. The shipped poses as a COLMAP folder holding the same downscaled photos
#    (images_2/, trained with --downscale 2), so that only the poses differ.
$ngp convert "$fox" --to colmap --skip-missing-images --out "$out/shipped" >/dev/null
mkdir -p "$out/shipped/images_2"
cp "$out/recovered/images/"* "$out/shipped/images_2/"

# 3. The same steps and seed from each; PSNR on the held-out photos.
for side in recovered shipped; do
  ds=1
  [ "$side" = shipped ] && ds=2
  $ngp train "$out/$side" --downscale $ds --steps "$steps" --seed 7 --aabb-scale 4 --quiet --out "$out/run-$side" --device cpu | tail -3
  $ngp eval "$out/run-$side/snapshot.ngp" "$out/$side" --downscale $ds --split test --full-size --json "$out/eval-$side.json" --device cpu | tail -2
done
