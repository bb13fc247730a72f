#!/usr/bin/env python3
"""Interleaved A/B of two ngp binaries on `ngp bench field`, for a machine
whose speed drifts (a shared VM): rounds of A B B A (then B A A B), each a
short `--trials 1` measurement, and the median of the per-pair ratios B/A
(the pair's two runs are seconds apart) and the best of each side.

usage: bench/ab_field.py A_BINARY B_BINARY [--rounds 4] [--batch 65536]
                         [--seconds 2] [-- extra `bench field` flags]
"""
import argparse, json, os, statistics, subprocess, sys, tempfile

ap = argparse.ArgumentParser()
ap.add_argument("a")
ap.add_argument("b")
ap.add_argument("--rounds", type=int, default=4)
ap.add_argument("--batch", default="65536")
ap.add_argument("--seconds", default="2")
args, extra = ap.parse_known_args()
extra = [x for x in extra if x != "--"]


def run(binary):
    fd, path = tempfile.mkstemp(suffix=".json")
    os.close(fd)
    cmd = [binary, "bench", "field", "--batch", args.batch, "--seconds", args.seconds, "--trials", "1",
           "--device", "cpu", "--json", path] + extra
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    with open(path) as f:
        r = json.load(f)[0]
    os.remove(path)
    return r["train_samples_per_sec"], r["inference_samples_per_sec"]


a, b = args.a, args.b
train, infer, best = [], [], {a: [0.0, 0.0], b: [0.0, 0.0]}
for i in range(args.rounds):
    order = [a, b, b, a] if i % 2 == 0 else [b, a, a, b]
    res = {a: [], b: []}
    for x in order:
        r = run(x)
        res[x].append(r)
        best[x] = [max(best[x][0], r[0]), max(best[x][1], r[1])]
    for (ta, ia), (tb, ib) in zip(res[a], res[b]):
        train.append(tb / ta)
        infer.append(ib / ia)
        print(f"A train {ta:9.0f} infer {ia:9.0f} | B train {tb:9.0f} infer {ib:9.0f} | x{tb / ta:.3f} x{ib / ia:.3f}",
              flush=True)
print(f"median of {len(train)} pairs: train x{statistics.median(train):.3f}, inference x{statistics.median(infer):.3f}")
print(f"best: A train {best[a][0]:.0f} infer {best[a][1]:.0f} | B train {best[b][0]:.0f} infer {best[b][1]:.0f}")
sys.exit(0)
