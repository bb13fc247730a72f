#!/usr/bin/env bash
# Side-by-side: ngp's CPU field vs the plain PyTorch CPU field, back to back
# on the same machine. Usage: [GRID=8x4] bench/compare_field.sh [seconds-per-measurement]
# (GRID: the hash grid's levels x features, both sides; default 16x2).
# Needs: cargo build --release -p ngp-cli; pip install torch numpy.
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-10}
out=${OUT:-bench/results}
mkdir -p "$out"
grid=${GRID:-16x2}
python3 bench/torch_field.py --batch 65536 262144 --seconds "$secs" --grid "$grid" --json "$out/torch_field.json"
target/release/ngp bench field --batch 65536,262144 --seconds "$secs" --trials 3 --grid "$grid" --device cpu \
  --json "$out/ngp_field.json"
python3 - "$out" <<'PY'
import json, sys
d = sys.argv[1]
t = json.load(open(f"{d}/torch_field.json"))
n = json.load(open(f"{d}/ngp_field.json"))
tb = {r["batch"]: r for r in t["results"]}
print(f"\n{'batch':>8} | {'ngp train':>10} | {'torch train':>11} | {'ratio':>6} | {'ngp infer':>10} | {'torch infer':>11} | {'ratio':>6}")
for r in n:
    b = r["batch"]; x = tb[b]
    print(f"{b:>8} | {r['train_samples_per_sec']:>10.0f} | {x['train_samples_per_sec']:>11.0f} | "
          f"{r['train_samples_per_sec']/x['train_samples_per_sec']:>5.1f}x | {r['inference_samples_per_sec']:>10.0f} | "
          f"{x['inference_samples_per_sec']:>11.0f} | {r['inference_samples_per_sec']/x['inference_samples_per_sec']:>5.1f}x")
PY
