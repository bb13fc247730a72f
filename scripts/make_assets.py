#!/usr/bin/env python3
"""Generates the project's own small test data in assets/ (standard library only).

assets/pattern.png: a 256x256 procedural image (rings, a checkerboard, a
colour gradient and sharp edges): detail at several scales, so a fit shows
the hash grid's levels at work. Deterministic; rerun to regenerate.
"""
import math
import struct
import zlib
from pathlib import Path


def png(path, w, h, pixel):
    rows = bytearray()
    for y in range(h):
        rows.append(0)
        for x in range(w):
            rows.extend(pixel(x, y))

    def chunk(tag, data):
        c = struct.pack(">I", len(data)) + tag + data
        return c + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    data = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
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


if __name__ == "__main__":
    out = Path(__file__).resolve().parent.parent / "assets"
    out.mkdir(exist_ok=True)
    png(out / "pattern.png", 256, 256, pattern)
    print("wrote", out / "pattern.png")
