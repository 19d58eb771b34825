"""Peak memory of a fit: `phongfit fit` from process start to exit, against loading the same
dataset alone and against the size of the dataset's arrays.

Datasets (synthetic, noise 0.01): a 4096x4096 sphere with 3 point lights in one image (the
largest size a user meets), and a 512x512 sphere seen in 48 images with one directional light
each (a photometric-stereo capture of DiLiGenT's size: 48 lights, about 0.2 M masked pixels).
Each figure is the peak resident memory (`ru_maxrss`) of its own process: `load` runs
`phongfit.load_dataset` alone, `fit` the whole CLI fit (a warm run: the compilation cache and
the stored solves filled by a run before it), `fit - load` is what the fit adds. The
dataset's arrays are its images and its G-buffer as loaded (both in the fit's
precision).

Run: `python experiments/16_fit_memory.py [MODEL ...]` (default: phong; both datasets' rows
for every model named). Writes experiments/results/16_fit_memory.md.
"""

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _results import publish  # noqa: E402

# Exit 0 or 1 (a fit that ran; 1: not converged or not all determined, said in the table);
# anything else is a failure of the run.
PEAK = ("import resource, subprocess, sys; code = subprocess.run(sys.argv[1:], "
        "capture_output=True).returncode; code in (0, 1) or sys.exit(code); "
        "print(code, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)")


def peak_mb(command, cache: Path) -> tuple[float, float, int]:
    """`(peak resident MB, seconds, exit code)` of `command` run in a process of its own,
    with `cache` as phongfit's cache folder."""
    start = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", PEAK, *command], check=True,
                         capture_output=True, text=True,
                         env={**os.environ, "PHONGFIT_CACHE": str(cache)})
    code, peak = out.stdout.split()[-2:]
    return int(peak) / 1024, time.perf_counter() - start, int(code)


LOAD = ("import jax; jax.config.update('jax_enable_x64', {}); import phongfit; "
        "phongfit.load_dataset({!r})")


def arrays_mb(path: Path, x64: bool) -> float:
    """The dataset's arrays as a fit in that precision loads them (the G-buffer follows
    JAX's precision, the images too)."""
    out = subprocess.run([sys.executable, "-c", f"import sys; sys.path.insert(0, "
                          f"{str(Path(__file__).parent)!r}); import jax; "
                          f"jax.config.update('jax_enable_x64', {x64}); "
                          f"from importlib import import_module; "
                          f"print(import_module('16_fit_memory')._arrays_mb({str(path)!r}))"],
                         check=True, capture_output=True, text=True)
    return float(out.stdout.split()[-1])


def _arrays_mb(path: str) -> float:
    import numpy as np

    import phongfit as pf

    dataset = pf.load_dataset(path)
    g = dataset.scene.gbuffer
    gbuffer = sum(np.asarray(a).nbytes for a in (g.position, g.normal, g.mask)
                  if a is not None)
    visibility = 0 if g.visibility is None else np.asarray(g.visibility).nbytes
    return (sum(e.pixels.nbytes for e in dataset.images) + gbuffer + visibility) / 2**20


def main(models: list[str]) -> None:
    import data_synth as ds

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(tmp) / "cache"
        large = ds.write_dataset(Path(tmp) / "large", size=4096, num_lights=3, noise=0.01,
                                 seed=0, file_format="npy")
        stereo = ds.write_dataset(Path(tmp) / "stereo", size=512, num_lights=48,
                                  capture="stereo", light_kind="directional", noise=0.01,
                                  seed=0, file_format="npy")
        cases = [(large, "4096² sphere, 3 lights, 1 image", m) for m in models]
        cases += [(stereo, "512² sphere, 48 images, 1 light each", m) for m in models]
        for path, name, model in cases:
            for precision in ([], ["--float32"]):
                x64 = not precision
                size = arrays_mb(path, x64)
                load, _, _ = peak_mb([sys.executable, "-c", LOAD.format(x64, str(path))],
                                     cache)
                command = [sys.executable, "-m", "phongfit", *precision, "fit", str(path),
                           "--model", model, "--quiet", "--out", str(Path(tmp) / "r.json")]
                peak_mb(command, cache)  # warms the caches: the figures are a warm run's
                fit, seconds, code = peak_mb(command, cache)
                rows.append(f"| {name} | {model} | {'float32' if precision else 'float64'} "
                            f"| {size:.0f} | {load:.0f} | {fit:.0f} | {fit - load:.0f} | "
                            f"{(fit - load) / size:.2f} | {seconds:.1f} | {code} |")
                print(rows[-1], flush=True)
    publish("16_fit_memory", [
        "# Peak memory of `phongfit fit` (MB, resident, each in its own process)", "",
        "| dataset | model | precision | dataset arrays | load | fit | fit - load | "
        "(fit - load) / arrays | fit s | exit |", "|---|---|---|---|---|---|---|---|---|---|",
        *rows, "", "exit 1: the fit ran but did not converge or left something undetermined "
        "(for float32 with many images, the float32 identifiability note of experiment 11)."])


if __name__ == "__main__":
    main(sys.argv[1:] or ["phong"])
