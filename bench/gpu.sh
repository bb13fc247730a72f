#!/usr/bin/env bash
# The GPU path on a machine with a hardware GPU (e.g. NVIDIA): builds, runs
# the CPU-GPU parity tests on that GPU, then the GPU benchmarks, writing
# JSON into bench/out/. Budgeted to finish in under 8 minutes on a fresh
# machine (most of it the first build). Usage: bench/gpu.sh [ADAPTER_NAME]
# (a substring of the adapter's name, as WGPU_ADAPTER_NAME; default: the
# best adapter, hardware first).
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

say "bench image: PSNR after 5, 15 and 30 s on the GPU"
timeout 120 $ngp bench image assets/pattern.png --device gpu --at 5,15,30 --json "$out/image_gpu.json"

say "NeRF training does not run on the GPU yet (bench nerf --device gpu refuses); done"
