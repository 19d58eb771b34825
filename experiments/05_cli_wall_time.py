"""CLI wall time: `phongfit fit` on a 256x256, 3-light dataset, from process start to exit.

Shows the first run (empty JAX compilation cache) and the second (the persistent cache that
`phongfit` sets up under ~/.cache/phongfit/jax, or $PHONGFIT_CACHE, is warm), beside the time
of `python -c "import jax, optimistix"` on the same machine. Writes
experiments/results/cli_wall_time.md.

Run: `python experiments/05_cli_wall_time.py` (about half a minute).
"""

import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _results import publish  # noqa: E402


def timed(command, env) -> float:
    start = time.perf_counter()
    subprocess.run(command, check=True, env=env, capture_output=True)
    return time.perf_counter() - start


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "PHONGFIT_CACHE": str(Path(tmp) / "cache")}
        dataset = Path(tmp) / "sphere"
        subprocess.run([sys.executable, "-m", "phongfit", "synth", "sphere", "--lights", "3",
                        "--size", "256", "--seed", "0", "--out", str(dataset)], check=True,
                       env=env, capture_output=True)
        fit = [sys.executable, "-m", "phongfit", "fit", str(dataset), "--quiet", "--out",
               str(Path(tmp) / "result.json")]
        imports = timed([sys.executable, "-c", "import jax, optimistix"], env)
        first = timed(fit, env)
        second = timed(fit, env)
        third = timed(fit, env)
    machine = f"{platform.machine()}, {platform.system()}, {os.cpu_count()} cores, CPU only"
    publish("cli_wall_time", [
        f"# `phongfit fit` wall time, 256x256, 3 lights ({machine})", "",
        "| run | seconds |", "|---|---|",
        f"| `python -c \"import jax, optimistix\"` | {imports:.2f} |",
        f"| `phongfit fit`, first run (cold compilation cache) | {first:.2f} |",
        f"| `phongfit fit`, second run (warm cache) | {second:.2f} |",
        f"| `phongfit fit`, third run (warm cache) | {third:.2f} |"])


if __name__ == "__main__":
    main()
