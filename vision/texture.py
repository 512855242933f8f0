"""The target's reference image: a photo-like procedural texture, rich in SIFT features, shipped as a PNG.

The shipped ``vision/assets/target_texture.png`` was made once by ``generate_texture(np.random.default_rng(2024))``
(``python -m servoplan.vision.texture`` rewrites it); ``load_texture()`` reads the shipped file.
"""

from __future__ import annotations

import argparse
from importlib import resources
from pathlib import Path

import cv2
import numpy as np

#: seed and size of the shipped reference image
TEXTURE_SEED = 2024
TEXTURE_SIZE = (600, 400)  # width, height in pixels (3:2 like the default 0.30 x 0.20 m top face)
TEXTURE_FILE = "target_texture.png"


def _fractal_noise(rng: np.random.Generator, width: int, height: int, octaves: int = 6) -> np.ndarray:
    """Multi-octave value noise in [0, 1], shape (height, width), float32 (clouds, stains, paper grain)."""
    out = np.zeros((height, width), np.float32)
    amp, total = 1.0, 0.0
    for o in range(octaves):
        cells = 2 ** (o + 2)
        grid = rng.random((cells * height // width + 2, cells + 2)).astype(np.float32)
        layer = cv2.resize(grid, (width, height), interpolation=cv2.INTER_CUBIC)
        out += amp * layer
        total += amp
        amp *= 0.55
    out /= total
    return (out - out.min()) / max(float(out.max() - out.min()), 1e-6)


def generate_texture(rng: np.random.Generator, width: int = TEXTURE_SIZE[0],
                     height: int = TEXTURE_SIZE[1]) -> np.ndarray:
    """A photo-like, non-repetitive, asymmetric BGR image (height, width, 3) uint8 for SIFT to lock on.

    Layers: a coloured fractal-noise background (like a printed photo of stone or foliage), scattered
    shaded blobs, rectangles, polylines and label text of random sizes, a few bright specks, then a light blur
    so the edges look photographic rather than synthetic.
    """
    base = _fractal_noise(rng, width, height)
    tint = rng.uniform(0.35, 1.0, size=3).astype(np.float32)
    img = np.empty((height, width, 3), np.float32)
    for c in range(3):
        img[:, :, c] = 255.0 * (0.25 + 0.6 * (tint[c] * base + (1 - tint[c]) * _fractal_noise(rng, width, height)))
    canvas = img.astype(np.uint8)
    scale = max(width, height)
    for _ in range(220):
        colour = tuple(int(v) for v in np.clip(rng.normal(img.mean(axis=(0, 1)), 70.0), 0, 255))
        kind = rng.integers(0, 4)
        cx, cy = int(rng.integers(0, width)), int(rng.integers(0, height))
        if kind == 0:
            axes = (int(rng.integers(3, scale // 14)), int(rng.integers(3, scale // 14)))
            cv2.ellipse(canvas, (cx, cy), axes, float(rng.uniform(0, 180)), 0, 360, colour, -1, cv2.LINE_AA)
        elif kind == 1:
            w, h = int(rng.integers(4, scale // 10)), int(rng.integers(4, scale // 10))
            box = cv2.boxPoints(((cx, cy), (w, h), float(rng.uniform(0, 90)))).astype(np.int32)
            cv2.fillPoly(canvas, [box], colour, cv2.LINE_AA)
        elif kind == 2:
            steps = rng.normal(0.0, scale / 40, size=(5, 2)).cumsum(axis=0)
            pts = (np.array([cx, cy]) + steps).astype(np.int32)
            cv2.polylines(canvas, [pts], False, colour, int(rng.integers(1, 4)), cv2.LINE_AA)
        else:
            text = "".join(chr(int(c)) for c in rng.integers(65, 91, size=int(rng.integers(2, 6))))
            cv2.putText(canvas, text, (cx, cy), cv2.FONT_HERSHEY_SIMPLEX, float(rng.uniform(0.4, 1.4)), colour,
                        int(rng.integers(1, 3)), cv2.LINE_AA)
    specks = rng.integers(0, [width, height], size=(300, 2))
    for x, y in specks:
        cv2.circle(canvas, (int(x), int(y)), 1, (235, 235, 235), -1, cv2.LINE_AA)
    grain = rng.normal(0.0, 4.0, size=canvas.shape).astype(np.float32)
    out = cv2.GaussianBlur(canvas.astype(np.float32) + grain, (0, 0), 0.7)
    return np.clip(out, 0, 255).astype(np.uint8)


def texture_path() -> Path:
    """Path of the shipped reference image."""
    return Path(str(resources.files("servoplan.vision") / "assets" / TEXTURE_FILE))


def load_texture() -> np.ndarray:
    """The shipped reference image, BGR (400, 600, 3) uint8."""
    img = cv2.imread(str(texture_path()), cv2.IMREAD_COLOR)
    if img is None:
        raise FileNotFoundError(f"reference texture missing: {texture_path()}")
    return img


def main(argv: list[str] | None = None) -> int:
    """Regenerate the shipped PNG (``python -m servoplan.vision.texture [--out FILE]``)."""
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--out", default=str(texture_path()))
    args = p.parse_args(argv)
    cv2.imwrite(args.out, generate_texture(np.random.default_rng(TEXTURE_SEED)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
