#!/usr/bin/env python3
"""Generates the project's own small test data in assets/ (standard library only).

assets/scene/: a tiny NeRF-synthetic scene (three spheres on a chequered
slab, Lambert shading with shadows, transparent background), 40 training
and 8 test views at 80x80 with transforms_{train,test}.json.

assets/pattern.png: a 256x256 procedural image (rings, a checkerboard, a
colour gradient and sharp edges): detail at several scales, so a fit shows
the hash grid's levels at work. Deterministic; rerun to regenerate.
"""
import json
import math
import struct
import zlib
from pathlib import Path


def png(path, w, h, pixel, colour_type=2):
    """Writes an 8-bit PNG: colour type 2 (RGB) or 6 (RGBA)."""
    rows = bytearray()
    for y in range(h):
        rows.append(0)
        for x in range(w):
            rows.extend(pixel(x, y))

    def chunk(tag, data):
        c = struct.pack(">I", len(data)) + tag + data
        return c + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    data = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, colour_type, 0, 0, 0))
    data += chunk(b"IDAT", zlib.compress(bytes(rows), 9)) + chunk(b"IEND", b"")
    Path(path).write_bytes(data)


def pattern(x, y, n=256):
    u, v = (x + 0.5) / n, (y + 0.5) / n
    r = math.hypot(u - 0.35, v - 0.4)
    rings = 0.5 + 0.5 * math.cos(r * 90.0)
    checker = ((x // 16) + (y // 16)) % 2
    disc = 1.0 if math.hypot(u - 0.72, v - 0.7) < 0.18 else 0.0
    red = 0.85 * rings * (1 - disc) + disc * 0.95
    green = 0.25 + 0.6 * u * (1 - disc) + disc * 0.8 * checker
    blue = 0.2 + 0.7 * v * checker * (1 - disc) + disc * 0.1
    return bytes(max(0, min(255, int(c * 255 + 0.5))) for c in (red, green, blue))




# ---------------------------------------------------------------------------
# assets/scene/: a tiny NeRF-synthetic scene (RGBA PNG, transforms_*.json).

def _norm(v):
    n = math.sqrt(sum(c * c for c in v))
    return [c / n for c in v]


def _cross(a, b):
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def _dot(a, b):
    return sum(x * y for x, y in zip(a, b))


SPHERES = [  # centre, radius, colour
    ([0.0, 0.0, 0.25], 0.55, (0.9, 0.2, 0.15)),
    ([0.75, 0.35, -0.1], 0.3, (0.15, 0.35, 0.95)),
    ([-0.6, 0.55, -0.15], 0.25, (0.95, 0.85, 0.2)),
]
BOX = ([-0.9, -0.9, -0.45], [0.9, 0.9, -0.3], (0.3, 0.8, 0.35))  # a slab under the spheres
LIGHT = _norm([0.4, -0.5, 0.75])


def _trace(o, d):
    best, hit = float("inf"), None
    for c, r, col in SPHERES:
        oc = [o[i] - c[i] for i in range(3)]
        b = _dot(oc, d)
        disc = b * b - (_dot(oc, oc) - r * r)
        if disc > 0:
            t = -b - math.sqrt(disc)
            if 1e-4 < t < best:
                p = [o[i] + t * d[i] for i in range(3)]
                best, hit = t, (_norm([p[i] - c[i] for i in range(3)]), col, p)
    lo, hi, col = BOX
    t0, t1, axis = -float("inf"), float("inf"), 0
    for a in range(3):
        if abs(d[a]) < 1e-12:
            if not lo[a] <= o[a] <= hi[a]:
                t0 = float("inf")
            continue
        ta, tb = (lo[a] - o[a]) / d[a], (hi[a] - o[a]) / d[a]
        if ta > tb:
            ta, tb = tb, ta
        if ta > t0:
            t0, axis = ta, a
        t1 = min(t1, tb)
    if t0 <= t1 and 1e-4 < t0 < best:
        n = [0.0, 0.0, 0.0]
        n[axis] = -1.0 if d[axis] > 0 else 1.0
        p = [o[i] + t0 * d[i] for i in range(3)]
        checker = (int(math.floor(p[0] * 4)) + int(math.floor(p[1] * 4))) % 2
        c = tuple(v * (0.7 + 0.3 * checker) for v in col)
        best, hit = t0, (n, c, p)
    return hit


def _shade(o, d):
    hit = _trace(o, d)
    if hit is None:
        return (0, 0, 0, 0)
    n, col, p = hit
    lam = max(0.0, _dot(n, LIGHT))
    if lam > 0 and _trace([p[i] + 1e-3 * n[i] for i in range(3)], LIGHT) is not None:
        lam *= 0.35
    k = 0.25 + 0.75 * lam
    return tuple(max(0, min(255, int(255 * c * k + 0.5))) for c in col) + (255,)


def make_scene(out, n_train=40, n_test=8, size=80, angle_x=0.6911112):
    out.mkdir(parents=True, exist_ok=True)
    f = 0.5 * size / math.tan(0.5 * angle_x)
    for split, n, seed in (("train", n_train, 0.0), ("test", n_test, 0.5)):
        (out / split).mkdir(exist_ok=True)
        frames = []
        for i in range(n):
            # Cameras on the upper hemisphere at radius 4 (golden-angle spiral), looking at the origin.
            k = i + seed
            z = 0.15 + 0.8 * (k + 0.5) / n
            phi = k * 2.399963
            rxy = math.sqrt(1 - z * z)
            pos = [4 * rxy * math.cos(phi), 4 * rxy * math.sin(phi), 4 * z]
            back = _norm(pos)
            right = _norm(_cross([0, 0, 1], back))
            up = _cross(back, right)
            c2w = [[right[r], up[r], back[r], pos[r]] for r in range(3)] + [[0, 0, 0, 1]]
            name = f"r_{i}"

            def pixel(x, y):
                dc = [(x + 0.5 - size / 2) / f, -(y + 0.5 - size / 2) / f, -1.0]
                d = _norm([sum(c2w[r][j] * dc[j] for j in range(3)) for r in range(3)])
                return bytes(_shade(pos, d))

            png(out / split / f"{name}.png", size, size, pixel, colour_type=6)
            frames.append({"file_path": f"./{split}/{name}", "transform_matrix": c2w})
        (out / f"transforms_{split}.json").write_text(
            json.dumps({"camera_angle_x": angle_x, "frames": frames}, indent=1)
        )
    print("wrote", out)


def make_knot(path, n_u=160, n_v=12, r_tube=0.12):
    """A (2,3) torus knot as a closed tube mesh (OBJ), outward-facing triangles."""
    def curve(t):
        r = 0.6 + 0.25 * math.cos(3 * t)
        return [r * math.cos(2 * t), 0.25 * math.sin(3 * t), r * math.sin(2 * t)]

    verts, faces = [], []
    for i in range(n_u):
        t = 2 * math.pi * i / n_u
        c, c2 = curve(t), curve(t + 1e-3)
        tan = _norm([c2[k] - c[k] for k in range(3)])
        nrm = _norm(_cross(tan, [0.0, 1.0, 0.0]))
        bin_ = _cross(tan, nrm)
        for j in range(n_v):
            a = 2 * math.pi * j / n_v
            verts.append([c[k] + r_tube * (math.cos(a) * nrm[k] + math.sin(a) * bin_[k]) for k in range(3)])
    for i in range(n_u):
        for j in range(n_v):
            a, b = i * n_v + j, i * n_v + (j + 1) % n_v
            c, d = ((i + 1) % n_u) * n_v + j, ((i + 1) % n_u) * n_v + (j + 1) % n_v
            faces += [(a, d, c), (a, b, d)]
    with open(path, "w") as f:
        f.write("# (2,3) torus knot tube, generated by scripts/make_assets.py\n")
        for v in verts:
            f.write("v %.5f %.5f %.5f\n" % tuple(v))
        for a, b, c in faces:
            f.write("f %d %d %d\n" % (a + 1, b + 1, c + 1))
    print("wrote", path)


if __name__ == "__main__":
    assets = Path(__file__).resolve().parent.parent / "assets"
    assets.mkdir(exist_ok=True)
    png(assets / "pattern.png", 256, 256, pattern)
    print("wrote", assets / "pattern.png")
    make_scene(assets / "scene")
    make_knot(assets / "knot.obj")
