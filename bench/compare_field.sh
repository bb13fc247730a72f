#!/usr/bin/env bash
# Side-by-side: ngp's CPU field vs the plain PyTorch CPU field on the same
# machine, interleaved: ROUNDS rounds (default 3), each one torch measurement
# then one ngp measurement of every batch size, so that both sides see the
# same moments of a shared machine. Prints every round's ratios and the
# medians. Usage: [GRID=8x4] [ROUNDS=3] bench/compare_field.sh [seconds-per-measurement]
# (GRID: the hash grid's levels x features, both sides; default 16x2).
# Needs: cargo build --release -p ngp-cli; pip install torch numpy.
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-10}
out=${OUT:-bench/results}
mkdir -p "$out"
grid=${GRID:-16x2}
rounds=${ROUNDS:-3}
for r in $(seq 1 "$rounds"); do
  python3 bench/torch_field.py --batch 65536 262144 --seconds "$secs" --grid "$grid" --json "$out/torch_field.$r.json" >/dev/null
  target/release/ngp bench field --batch 65536,262144 --seconds "$secs" --trials 1 --grid "$grid" --device cpu \
    --json "$out/ngp_field.$r.json" >/dev/null
done
python3 - "$out" "$rounds" <<'PY'
import json, statistics, sys
d, rounds = sys.argv[1], int(sys.argv[2])
rows = {}
for r in range(1, rounds + 1):
    t = {x["batch"]: x for x in json.load(open(f"{d}/torch_field.{r}.json"))["results"]}
    for x in json.load(open(f"{d}/ngp_field.{r}.json")):
        b = x["batch"]
        rows.setdefault(b, []).append((x["train_samples_per_sec"], t[b]["train_samples_per_sec"],
                                       x["inference_samples_per_sec"], t[b]["inference_samples_per_sec"]))
print(f"{'batch':>8} | {'round':>5} | {'ngp train':>10} | {'torch train':>11} | {'ratio':>6} | "
      f"{'ngp infer':>10} | {'torch infer':>11} | {'ratio':>6}")
for b, rs in rows.items():
    for i, (nt, tt, ni, ti) in enumerate(rs):
        print(f"{b:>8} | {i + 1:>5} | {nt:>10.0f} | {tt:>11.0f} | {nt / tt:>5.1f}x | {ni:>10.0f} | {ti:>11.0f} | {ni / ti:>5.1f}x")
    med = lambda k: statistics.median(r[k] for r in rs)
    rt = statistics.median(r[0] / r[1] for r in rs)
    ri = statistics.median(r[2] / r[3] for r in rs)
    print(f"{b:>8} | {'med':>5} | {med(0):>10.0f} | {med(1):>11.0f} | {rt:>5.1f}x | {med(2):>10.0f} | {med(3):>11.0f} | {ri:>5.1f}x")
PY
