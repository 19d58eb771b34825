"""Experiment 13: how long loading a real capture's images takes.

96 16-bit RGB PNGs of 512x612 (the size of a DiLiGenT object), noise-like content (so the
compression has real work), written once, then `phongfit.load_dataset` timed (median of 3),
against the decode alone (`read_image` of every file) and against pypng, the reader before
this change, on the same files. The issue's goal: under 2 s for the 96 images.

Writes experiments/results/13_image_loading.md.
Run: `python experiments/13_image_loading.py` (about a minute on 2 cores; needs pypng, in
the test extra).
"""

import datetime
import os
import platform
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _results import commit as results_commit  # noqa: E402
from _results import median_time, publish  # noqa: E402

COUNT, HEIGHT, WIDTH = 96, 512, 612


def pypng_read(path):
    import png

    width, height, rows, info = png.Reader(filename=str(path)).asDirect()
    return np.vstack([np.asarray(r, np.uint16) for r in rows]).reshape(height, width, 3)


def main():
    code = results_commit()
    import jax

    import phongfit as pf

    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        y, x = np.mgrid[-1:1:HEIGHT * 1j, -1:1:WIDTH * 1j]
        inside = x**2 + y**2 < 0.9
        normal = np.stack([x, y, np.sqrt(np.clip(1 - x**2 - y**2, 0, 1))], -1)
        normal = np.where(inside[..., None], normal / np.linalg.norm(normal, axis=-1,
                                                                    keepdims=True), 0)
        scene = pf.Scene(pf.DistantCamera([0, 0, 1]), [pf.DirectionalLight([0, 0, 1])],
                         pf.GBuffer(np.zeros((HEIGHT, WIDTH, 3)), normal, inside))
        base = np.clip(normal[..., 2:3] * np.ones(3), 0, 1) * 0.8
        images = [np.clip(base + rng.normal(0, 0.01, base.shape), 0, 1) for _ in range(COUNT)]
        path = pf.save_dataset(Path(tmp) / "d", scene, images, lights=[[0]] * COUNT,
                               encoding="linear", bits=16)
        files = sorted(path.glob("*.png"))
        megabytes = sum(f.stat().st_size for f in files) / 1e6
        load = median_time(lambda: pf.load_dataset(path), 3)
        decode = median_time(lambda: [pf.read_image(f, "linear") for f in files], 3)  # 1 thread
        old = median_time(lambda: [pypng_read(f) for f in files], 1)
    lines = [
        "# Experiment 13: loading 96 16-bit PNGs of 512x612",
        "",
        f"commit {code}, {platform.machine()} {platform.system()} ({os.cpu_count()} cores), "
        f"Python {platform.python_version()}, JAX {jax.__version__}, "
        f"{datetime.date.today()}; {megabytes:.0f} MB of PNG",
        "",
        "| what | seconds |",
        "|---|---|",
        f"| `load_dataset` (decode on a thread per core, validation), median of 3 | "
        f"{load:.2f} |",
        f"| decode alone, one thread (`read_image` of every file), median of 3 | {decode:.2f} |",
        f"| pypng decode (the reader before this change), once | {old:.2f} |",
        "",
        f"Goal: under 2 s for the 96 images: {'met' if load < 2 else 'not met'}.",
    ]
    publish("13_image_loading", lines)


if __name__ == "__main__":
    main()
