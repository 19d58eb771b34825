"""CLI wall time: `phongfit fit` on a 256x256, 3-light dataset, from process start to exit.

Shows the first run (empty caches), warm runs (JAX's persistent compilation cache and the
stored solves that `phongfit` keeps under ~/.cache/phongfit/jax, or $PHONGFIT_CACHE), with
progress on and with `--quiet`, in float64 and float32, and a warm run whose stored solves were
removed (XLA's compiled programs still cached: what tracing and lowering cost), beside the time
of `python -c "import jax, optimistix, phongfit"` on the same machine. Warm figures are
medians of 5 runs (min and max beside). Writes experiments/results/cli_wall_time.md.

Run: `python experiments/05_cli_wall_time.py` (about a minute and a half).
"""

import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _results import publish  # noqa: E402

REPEATS = 5


def timed(command, env) -> float:
    start = time.perf_counter()
    subprocess.run(command, check=True, env=env, capture_output=True)
    return time.perf_counter() - start


def spread(command, env) -> str:
    times = [timed(command, env) for _ in range(REPEATS)]
    return f"{statistics.median(times):.2f} | {min(times):.2f} | {max(times):.2f}"


def main() -> None:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(tmp) / "cache"
        env = {**os.environ, "PHONGFIT_CACHE": str(cache)}
        dataset = Path(tmp) / "sphere"
        subprocess.run([sys.executable, "-m", "phongfit", "synth", "sphere", "--lights", "3",
                        "--size", "256", "--seed", "0", "--out", str(dataset)], check=True,
                       env=env, capture_output=True)
        rows.append(("`python -c \"import jax, optimistix, phongfit\"`",
                     spread([sys.executable, "-c", "import jax, optimistix, phongfit"], env)))
        for precision in ([], ["--float32"]):
            name = "float32" if precision else "float64"
            fit = [sys.executable, "-m", "phongfit", *precision, "fit", str(dataset), "--out",
                   str(Path(tmp) / "result.json")]
            shutil.rmtree(cache, ignore_errors=True)
            rows.append((f"{name}: first run (empty caches), progress on",
                         f"{timed(fit, env):.2f} | - | -"))
            rows.append((f"{name}: warm, progress on", spread(fit, env)))
            rows.append((f"{name}: warm, `--quiet`", spread([*fit, "--quiet"], env)))
            shutil.rmtree(cache / "phongfit-solves")
            rows.append((f"{name}: XLA cache warm, stored solves removed, progress on",
                         f"{timed(fit, env):.2f} | - | -"))
    machine = f"{platform.machine()}, {platform.system()}, {os.cpu_count()} cores, CPU only"
    publish("cli_wall_time", [
        f"# `phongfit fit` wall time, 256x256, 3 lights ({machine})", "",
        "| run | median s | min s | max s |", "|---|---|---|---|",
        *[f"| {name} | {times} |" for name, times in rows]])


if __name__ == "__main__":
    main()
