#!/usr/bin/env bash
# The GPU path on a machine with a hardware GPU (e.g. NVIDIA): builds, runs
# the CPU-GPU parity tests on that GPU, then the GPU benchmarks, writing
# JSON into bench/out/. Budgeted to finish in under 10 minutes on a fresh
# machine (most of it the first build). Usage: bench/gpu.sh [ADAPTER_NAME]
# (a substring of the adapter's name, as WGPU_ADAPTER_NAME; default: the
# best adapter, hardware first). NGP_LEGO: the NeRF-synthetic lego folder
# (default ../shared/data/nerf/lego; the NeRF benchmark is skipped without it).
# NGP_BUNNY: a mesh for the SDF rows (default ../shared/data/sdf/bunny.obj).
set -euo pipefail
cd "$(dirname "$0")/.."
if [ $# -gt 0 ]; then export WGPU_ADAPTER_NAME="$1"; fi
out=bench/out
mkdir -p "$out"
start=$(date +%s)
say() { echo "[$(( $(date +%s) - start )) s] $*"; }

say "build"
cargo build --release -p ngp-cli
ngp=target/release/ngp
$ngp devices

say "parity tests on the GPU (fail instead of skipping without one)"
NGP_REQUIRE_GPU=1 timeout 240 cargo test --release -p ngp-wgsl

say "bench field: the standard NeRF field on the GPU vs the CPU"
timeout 120 $ngp bench field --device gpu --batch 65536,262144 --seconds 3 --trials 1 --json "$out/field_gpu.json"

# Each GPU bench prints (and writes as `per_kernel` in its JSON) every
# kernel's GPU time per step from timestamp queries.
say "bench image: PSNR after 5, 15 and 30 s on the GPU"
timeout 120 $ngp bench image assets/pattern.png --device gpu --at 5,15,30 --json "$out/image_gpu.json"

lego="${NGP_LEGO:-../shared/data/nerf/lego}"
if [ -d "$lego" ]; then
  say "bench nerf: lego test PSNR after 10, 30 and 60 s of GPU training (10 test views, 800x800)"
  timeout 200 $ngp bench nerf "$lego" --device gpu --at 10,30,60 --views 10 --json "$out/nerf_gpu.json"
  say "render: lego 800x800 test views on the GPU from a 60 s snapshot"
  timeout 120 $ngp train "$lego" --device gpu --seconds 60 --quiet --out "$out/lego_run"
  timeout 60 $ngp eval "$out/lego_run/snapshot.ngp" "$lego" --views 3 --device gpu --json "$out/lego_eval_gpu.json"
  say "train: lego with the proposal sampler (seed 001's row A, 32 + 32 samples), 60 s on the GPU; 3 test views rendered on the GPU"
  timeout 120 $ngp train "$lego" --device gpu --sampler proposal --samples 32,32 --seconds 60 --quiet \
    --out "$out/lego_proposal_run" --json "$out/lego_proposal_train_gpu.json"
  timeout 60 $ngp eval "$out/lego_proposal_run/snapshot.ngp" "$lego" --views 3 --device gpu --json "$out/lego_proposal_eval.json"
  say "single network (seed 000's 4 x 64, skip, softplus / sigmoid heads): lego, 60 s of GPU training, 3 test views"
  timeout 120 $ngp train "$lego" --device gpu --network single --seconds 60 --quiet --out "$out/lego_single"
  timeout 60 $ngp eval "$out/lego_single/snapshot.ngp" "$lego" --views 3 --device gpu --json "$out/lego_single_eval_gpu.json"
  say "bench view: the viewer's GPU path, 1920x1080 novel views of the lego snapshot (fps)"
  timeout 60 $ngp bench view "$out/lego_run/snapshot.ngp" --device gpu --size 1920x1080 --frames 30 --json "$out/view_gpu.json"
else
  say "no lego at $lego (set NGP_LEGO): NeRF benchmark skipped"
fi
bunny="${NGP_BUNNY:-../shared/data/sdf/bunny.obj}"
if [ -f "$bunny" ]; then
  say "bench sdf: bunny IoU / Chamfer after 5 and 15 s of GPU training (batches drawn on the device), CPU alongside"
  timeout 120 $ngp bench sdf "$bunny" --device gpu --at 5,15 --json "$out/sdf_gpu.json"
  timeout 120 $ngp bench sdf "$bunny" --device cpu --at 5,15 --json "$out/sdf_cpu.json"
else
  say "no bunny at $bunny (set NGP_BUNNY): SDF benchmark skipped"
fi
# Not here: `ngp ablate --device gpu` (seed 001's four rows) needs a scene
# with depth maps (`ngp synth`).
say "done"
