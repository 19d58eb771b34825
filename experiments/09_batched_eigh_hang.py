"""The many-image hang and what its remedy costs.

A fit of many images (e.g. 96 images of 256², one light each) hung inside XLA with every
thread idle. gdb on the hung process showed two XLA intra-op pool workers, each inside
jaxlib's batched LAPACK `eigh` kernel (`lapack_dsyevd_ffi` -> `jax::ParallelBatchMap` ->
`BlockingCounter::Wait`): each had split its batch of three matrices (one per colour channel)
into tasks on the same pool and waited for them, and with both workers of a 2-core machine
waiting, nothing could run the tasks. The two `eigh`s are the golden-section start's pair of
independent linear solves; a batch is only split when the matrices are large (1 + 2 lights
rows), which is why only fits with many lights or images hung. `phongfit._linalg.eigh`
decomposes one matrix per LAPACK call (also under `vmap`), which never enters that path.

This script measures the cost of the remedy on fits that did not hang before, by timing each
fit with the old batched call patched back in ("batched") and with the remedy ("one by one"),
float64, compile excluded (median of 5, after a warm-up fit); and it times, in a subprocess,
one fit that hung before (128 images of 16², one light each). Writes
experiments/results/09_batched_eigh_hang.md.

Run: `python experiments/09_batched_eigh_hang.py` (about 3 minutes on 2 cores).
"""

import datetime
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import data_synth as ds  # noqa: E402
import phongfit as pf  # noqa: E402
from phongfit import _solve, _start  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from _results import median_time, publish  # noqa: E402

sys.path.insert(0, str(Path(__file__).parents[1] / "tests"))
from test_many_images import _MANY_IMAGES  # noqa: E402

CASES = (  # (images, lights per image, size, lights in the scene)
    (1, 3, 256, 3),
    (8, 1, 128, 8),
    (16, 1, 128, 16),
    (48, 1, 64, 24),
)


def _problem(images: int, per_image: int, size: int, num_lights: int):
    scene = ds.make_scene("sphere", size=size, num_lights=num_lights, seed=1,
                          light_kind="directional")
    truth = ds.make_params(ds.MATERIALS["satin"], num_lights)
    lights = ([list(range(num_lights))] if images == 1
              else [[i % num_lights] for i in range(images)])
    observed = ds.render_images(scene, truth, lights, ds.Sensor(clip=False))
    return scene.phongfit_scene(), observed, lights, {"Ia": np.asarray(truth.Ia).tolist()}


def _use(eigh) -> None:
    _solve.eigh = _start.eigh = eigh


def worker(case: int, path: str) -> None:
    """Time one case with one path (run in a subprocess, so a hang is a timeout)."""
    if path == "batched":
        _use(jnp.linalg.eigh)
    scene, observed, lights, known = _problem(*CASES[case])
    run = lambda: pf.fit(scene, observed, lights=lights, known=known)  # noqa: E731
    run()
    print(median_time(run, 5))


def _in_subprocess(case: int, path: str, timeout: float) -> str:
    try:
        done = subprocess.run([sys.executable, __file__, "--worker", str(case), path],
                              capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return f"hung (> {timeout:.0f} s)"
    if done.returncode != 0:
        return f"failed ({done.stderr.strip().splitlines()[-1]})"
    return f"{float(done.stdout.split()[-1]) * 1e3:.0f}"


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, cwd=Path(__file__).parent).stdout.strip()
    except OSError:
        return "unknown"


def main() -> None:
    rows = []
    for case, (images, per_image, size, num_lights) in enumerate(CASES):
        batched = _in_subprocess(case, "batched", 120)
        one_by_one = _in_subprocess(case, "one-by-one", 600)
        ratio = (f"{float(one_by_one) / float(batched):.2f}"
                 if batched.isdigit() and one_by_one.isdigit() else "-")
        rows.append(f"| {images} | {per_image} | {size}² | {num_lights} | {batched} | "
                    f"{one_by_one} | {ratio} |")
        print(rows[-1], flush=True)
    begin = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", _MANY_IMAGES], capture_output=True,
                          text=True, timeout=900)
    hung_case = time.perf_counter() - begin
    machine = (f"{platform.machine()}, {os.cpu_count()} cores, CPU only, "
               f"JAX {jax.__version__}")
    publish("09_batched_eigh_hang", [
        f"# The batched-eigh hang: cost of the remedy ({machine}; commit {_commit()}; "
        f"{datetime.date.today()})", "",
        "Fit time in ms, float64, median of 5 after a warm-up fit (compile excluded), each "
        "path in its own process. 'batched': jaxlib's batched `eigh`, as before (a process "
        "that does not finish in 120 s is reported hung); 'one by one': "
        "`phongfit._linalg.eigh`.",
        "", "| images | lights on per image | size | lights | batched ms | one by one ms | "
        "ratio |", "|---|---|---|---|---|---|---|", *rows, "",
        f"A fit that hung before (128 images of 16², one directional light each, in a "
        f"subprocess, compile included): {hung_case:.1f} s, exit code {done.returncode}, "
        f"`{done.stdout.strip()}`."])


if __name__ == "__main__":
    if sys.argv[1:2] == ["--worker"]:
        worker(int(sys.argv[2]), sys.argv[3])
    else:
        main()
