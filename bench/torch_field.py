#!/usr/bin/env python3
"""Plain PyTorch (CPU) baseline of the instant-ngp NeRF field.

This is the "what a user would write" version: nn.Embedding tables, index
tensors, nn.Linear(bias=False), autograd and torch.optim.Adam. There are no
custom kernels, no torch.compile and no fused ops. The sizes are the same as
the Rust field's NeRF configuration:

  hash grid   3D, L=16 levels, F=2 features, T=2^19, N_min=16, N_max=2048
  density MLP 32 -> 64 (ReLU) -> 16, no biases; sigma = exp(out[0])
  SH          degree 4 (16 coefficients), tiny-cuda-nn constants
  colour MLP  15 + 16 = 31 -> 64 (ReLU) -> 64 (ReLU) -> 3, sigmoid, no biases

It measures training steps (forward + MSE losses + backward + Adam) and
inference (forward under torch.no_grad()) in samples per second.

    python3 bench/torch_field.py --batch 65536 262144 --seconds 10 --json out.json
"""

import argparse
import json
import math
import platform
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

# ---------------------------------------------------------------- constants

N_LEVELS = 16
N_FEATURES = 2
LOG2_T = 19
N_MIN = 16
N_MAX = 2048
PER_LEVEL_SCALE = math.exp((math.log(N_MAX) - math.log(N_MIN)) / (N_LEVELS - 1))

PRIMES = (1, 2654435761, 805459861)
MASK32 = 0xFFFFFFFF


# ---------------------------------------------------------------- encodings


class HashGrid(nn.Module):
    """Multiresolution hash encoding of points in [0,1]^3 (tiny-cuda-nn rules)."""

    def __init__(self, n_levels=N_LEVELS, n_features=N_FEATURES, log2_t=LOG2_T,
                 n_min=N_MIN, per_level_scale=PER_LEVEL_SCALE):
        super().__init__()
        t = 1 << log2_t
        self.t = t
        self.n_features = n_features
        self.levels = []  # (scale, resolution, hashed)
        tables = []
        log2_b = torch.tensor(math.log2(per_level_scale), dtype=torch.float32)
        for l in range(n_levels):
            # Same float32 arithmetic as tiny-cuda-nn / the Rust field:
            # exp2(l * log2(b)) * N_min - 1.
            scale = float(torch.exp2(l * log2_b) * n_min - 1.0)
            res = math.ceil(scale) + 1
            dense = res ** 3
            hashed = dense > t
            entries = t if hashed else (dense + 7) // 8 * 8
            emb = nn.Embedding(entries, n_features)
            nn.init.uniform_(emb.weight, -1e-4, 1e-4)
            tables.append(emb)
            self.levels.append((scale, res, hashed))
        self.tables = nn.ModuleList(tables)
        # The 8 corners of a cell, as 0/1 offsets: [8, 3].
        corners = torch.tensor([[(c >> d) & 1 for d in range(3)] for c in range(8)],
                               dtype=torch.int64)
        self.register_buffer("corners", corners, persistent=False)

    @property
    def n_output_dims(self):
        return len(self.levels) * self.n_features

    def forward(self, x):  # x: [B, 3] in [0,1]
        outs = []
        corners = self.corners  # [8, 3]
        for (scale, res, hashed), table in zip(self.levels, self.tables):
            pos = x * scale + 0.5                      # [B, 3]
            cell_f = torch.floor(pos)
            frac = pos - cell_f                        # [B, 3]
            cell = cell_f.to(torch.int64)
            c = cell[:, None, :] + corners[None, :, :]  # [B, 8, 3]
            if hashed:
                h = c[..., 0] * PRIMES[0]
                h = h ^ ((c[..., 1] * PRIMES[1]) & MASK32)
                h = h ^ ((c[..., 2] * PRIMES[2]) & MASK32)
                idx = (h & MASK32) & (self.t - 1)
            else:
                c = c.clamp(max=res - 1)
                idx = c[..., 0] + c[..., 1] * res + c[..., 2] * (res * res)
            # Trilinear weights: prod_d (frac_d if corner bit else 1 - frac_d).
            w = torch.where(corners[None, :, :].bool(), frac[:, None, :],
                            1.0 - frac[:, None, :]).prod(dim=-1)  # [B, 8]
            feats = table(idx)                          # [B, 8, F]
            outs.append((w[..., None] * feats).sum(dim=1))  # [B, F]
        return torch.cat(outs, dim=-1)                  # [B, L*F]


def sh_deg4(d):
    """Real spherical harmonics, degree 4 (16 coeffs), of unit directions [B, 3]."""
    x, y, z = d.unbind(-1)
    xy, xz, yz = x * y, x * z, y * z
    x2, y2, z2 = x * x, y * y, z * z
    return torch.stack([
        torch.full_like(x, 0.28209479177387814),
        -0.48860251190291987 * y,
        0.48860251190291987 * z,
        -0.48860251190291987 * x,
        1.0925484305920792 * xy,
        -1.0925484305920792 * yz,
        0.94617469575755997 * z2 - 0.31539156525251999,
        -1.0925484305920792 * xz,
        0.54627421529603959 * x2 - 0.54627421529603959 * y2,
        0.59004358992664352 * y * (-3.0 * x2 + y2),
        2.8906114426405538 * xy * z,
        0.45704579946446572 * y * (1.0 - 5.0 * z2),
        0.3731763325901154 * z * (5.0 * z2 - 3.0),
        0.45704579946446572 * x * (1.0 - 5.0 * z2),
        1.4453057213202769 * z * (x2 - y2),
        0.59004358992664352 * x * (-x2 + 3.0 * y2),
    ], dim=-1)


# ---------------------------------------------------------------- field


def grid_of(shape):
    """HashGrid of a `LxF` shape (levels x features), T and N_min..N_max kept (as `ngp --grid`)."""
    levels, features = (int(x) for x in shape.lower().split("x"))
    scale = math.exp((math.log(N_MAX) - math.log(N_MIN)) / (levels - 1)) if levels > 1 else 1.0
    return HashGrid(n_levels=levels, n_features=features, per_level_scale=scale)


class NerfField(nn.Module):
    def __init__(self, shape="16x2"):
        super().__init__()
        self.grid = grid_of(shape)
        self.density_mlp = nn.Sequential(
            nn.Linear(self.grid.n_output_dims, 64, bias=False),
            nn.ReLU(),
            nn.Linear(64, 16, bias=False),
        )
        self.color_mlp = nn.Sequential(
            nn.Linear(15 + 16, 64, bias=False),
            nn.ReLU(),
            nn.Linear(64, 64, bias=False),
            nn.ReLU(),
            nn.Linear(64, 3, bias=False),
        )

    def forward(self, pos, dirs):
        h = self.density_mlp(self.grid(pos))            # [B, 16]
        sigma = torch.exp(h[:, 0])                      # [B]
        geo = h[:, 1:]                                  # [B, 15]
        rgb = torch.sigmoid(self.color_mlp(torch.cat([geo, sh_deg4(dirs)], dim=-1)))
        return sigma, rgb


# ---------------------------------------------------------------- benchmark


def make_inputs(batch, gen):
    pos = torch.rand(batch, 3, generator=gen)
    dirs = torch.randn(batch, 3, generator=gen)
    dirs = dirs / dirs.norm(dim=-1, keepdim=True)
    target_rgb = torch.rand(batch, 3, generator=gen)
    target_sigma = torch.rand(batch, generator=gen)
    return pos, dirs, target_rgb, target_sigma


def run_timed(step, seconds):
    """One warm-up call, then calls until `seconds` have passed. Returns (steps, elapsed)."""
    step()
    n = 0
    t0 = time.perf_counter()
    while True:
        step()
        n += 1
        elapsed = time.perf_counter() - t0
        if elapsed >= seconds:
            return n, elapsed


def bench_batch(batch, seconds, seed, shape):
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    model = NerfField(shape)
    opt = torch.optim.Adam(model.parameters(), lr=1e-2, betas=(0.9, 0.99), eps=1e-15)
    pos, dirs, target_rgb, target_sigma = make_inputs(batch, gen)
    last_loss = [float("nan")]

    def train_step():
        opt.zero_grad(set_to_none=True)
        sigma, rgb = model(pos, dirs)
        loss = F.mse_loss(rgb, target_rgb) + F.mse_loss(sigma, target_sigma)
        loss.backward()
        opt.step()
        last_loss[0] = loss.detach()

    def infer_step():
        with torch.no_grad():
            model(pos, dirs)

    first_loss = None
    with torch.no_grad():
        s, c = model(pos, dirs)
        first_loss = float(F.mse_loss(c, target_rgb) + F.mse_loss(s, target_sigma))

    train_steps, train_t = run_timed(train_step, seconds)
    infer_steps, infer_t = run_timed(infer_step, seconds)
    return {
        "batch": batch,
        "train_steps": train_steps,
        "train_seconds": train_t,
        "train_samples_per_sec": train_steps * batch / train_t,
        "train_ms_per_step": 1e3 * train_t / train_steps,
        "inference_steps": infer_steps,
        "inference_seconds": infer_t,
        "inference_samples_per_sec": infer_steps * batch / infer_t,
        "inference_ms_per_step": 1e3 * infer_t / infer_steps,
        "initial_loss": first_loss,
        "final_loss": float(last_loss[0]),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch", type=int, nargs="+", default=[1 << 16, 1 << 18],
                    help="batch sizes (samples per step); default 65536 262144")
    ap.add_argument("--seconds", type=float, default=10.0,
                    help="seconds per measurement (train and inference each); default 10")
    ap.add_argument("--threads", type=int, default=None,
                    help="torch.set_num_threads; default: torch's default")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--grid", default="16x2",
                    help="levels x features per level (T and N 16..2048 kept, as ngp's --grid); default 16x2")
    ap.add_argument("--json", metavar="PATH", default=None, help="write results as JSON")
    args = ap.parse_args()

    if args.threads is not None:
        torch.set_num_threads(args.threads)
    threads = torch.get_num_threads()

    n_params = sum(p.numel() for p in NerfField(args.grid).parameters())
    print(f"torch {torch.__version__}, {threads} threads, {platform.processor() or platform.machine()}, "
          f"grid {args.grid}, {n_params} parameters, {args.seconds:g} s per measurement")

    results = []
    for b in args.batch:
        r = bench_batch(b, args.seconds, args.seed, args.grid)
        results.append(r)
        print(f"  batch {b}: train {r['train_steps']} steps, inference {r['inference_steps']} steps, "
              f"loss {r['initial_loss']:.4f} -> {r['final_loss']:.4f}", flush=True)

    print()
    print(f"{'batch':>8} | {'train samples/s':>16} | {'train ms/step':>13} | "
          f"{'infer samples/s':>16} | {'infer ms/step':>13}")
    print("-" * 79)
    for r in results:
        print(f"{r['batch']:>8} | {r['train_samples_per_sec']:>16,.0f} | {r['train_ms_per_step']:>13.1f} | "
              f"{r['inference_samples_per_sec']:>16,.0f} | {r['inference_ms_per_step']:>13.1f}")

    if args.json:
        out = {
            "implementation": "pytorch-cpu-naive",
            "torch_version": torch.__version__,
            "threads": threads,
            "python": platform.python_version(),
            "machine": platform.machine(),
            "grid": args.grid,
            "n_params": n_params,
            "seconds_per_measurement": args.seconds,
            "results": results,
        }
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)
        print(f"\nwrote {args.json}")


if __name__ == "__main__":
    main()
