"""CLI wall time: `phongfit fit` on a 256x256, 3-light dataset, from process start to exit.

Shows the first run (empty caches), warm runs (JAX's persistent compilation cache and the
stored solves that `phongfit` keeps under ~/.cache/phongfit/jax, or $PHONGFIT_CACHE), with
progress on and with `--quiet`, in float64 and float32, and a warm run whose stored solves were
removed (XLA's compiled programs still cached: what tracing and lowering cost), beside the time
of `python -c "import jax, optimistix, phongfit"` on the same machine. `phongfit` ends its
process at once after the command (no interpreter teardown, a third of a second or more after
importing JAX); the import is timed both as it is and ending the same way, and the fit's time
over each is printed. The Phong fit in both
precisions; GGX and Strauss in float64, whose fits of these Phong images are not exact, so
each is compared with the simpler Phong fit (of its own copy of the masked pixels), as every
`phongfit fit --model ggx` or `--model strauss` of a real capture is. Warm figures and the
import are medians of 7 rounds (min and max beside), each round running the import and every
warm fit once, so that the machine's drift falls on all alike.

Where a warm run's time over the import goes: in a process of its own with the same warm
caches, each fit's first `phongfit.fit` of the dataset (its compiled programs read from the
caches), the seconds spent reading XLA's compiled programs from the compilation cache
(`jax._src.compilation_cache.get_executable_and_time`, JAX's own function, timed around each
call: decompressing and deserialising each program; summed over the threads that call it,
as the stored solves a fit calls after its first are read ahead beside it,
`phongfit.fitting._stored`), and the same fit again in that process (the fit's own work,
nothing read). Each median of 3 processes.

Writes experiments/results/cli_wall_time.md.
Run: `python experiments/05_cli_wall_time.py` (about ten minutes).
"""

import json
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

REPEATS = 7


def timed(command, env) -> float:
    start = time.perf_counter()
    subprocess.run(command, check=True, env=env, capture_output=True)
    return time.perf_counter() - start


def spread(times) -> str:
    return f"{statistics.median(times):.2f} | {min(times):.2f} | {max(times):.2f}"


def split(dataset: str, model: str, float32: bool) -> dict:
    """In this process, with the caches of `PHONGFIT_CACHE` warm: the first fit's seconds,
    the seconds of it spent reading compiled programs from the compilation cache, and the
    seconds of the same fit again."""
    import jax

    jax.config.update("jax_enable_x64", not float32)
    from jax._src import compilation_cache

    import phongfit as pf

    pf.keep_compiled()
    reading = []
    read = compilation_cache.get_executable_and_time

    def timed_read(*args, **kwargs):
        start = time.perf_counter()
        try:
            return read(*args, **kwargs)
        finally:
            reading.append(time.perf_counter() - start)

    compilation_cache.get_executable_and_time = timed_read
    data = pf.load_dataset(dataset)
    seconds = []
    for _ in range(2):
        start = time.perf_counter()
        pf.fit(data, model=model)
        seconds.append(time.perf_counter() - start)
    return {"first": seconds[0], "reading": sum(reading), "programs": len(reading),
            "again": seconds[1]}


def splits(dataset, env) -> list:
    """Rows: per fit, the medians over 3 processes of `split`."""
    rows = []
    for name, model, float32 in (("float64", "phong", False), ("float32", "phong", True),
                                 ("ggx, float64", "ggx", False),
                                 ("strauss, float64", "strauss", False)):
        runs = [json.loads(subprocess.run(
            [sys.executable, __file__, "--split", str(dataset), model, str(float32)],
            check=True, env=env, capture_output=True, text=True).stdout.splitlines()[-1])
            for _ in range(3)]
        median = {key: statistics.median(run[key] for run in runs) for key in runs[0]}
        rows.append(f"| {name} | {median['first']:.2f} | {median['reading']:.2f} "
                    f"({median['programs']:.0f} programs) | {median['again']:.2f} |")
    return rows


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(tmp) / "cache"
        env = {**os.environ, "PHONGFIT_CACHE": str(cache)}
        dataset = Path(tmp) / "sphere"
        subprocess.run([sys.executable, "-m", "phongfit", "synth", "sphere", "--lights", "3",
                        "--size", "256", "--seed", "0", "--out", str(dataset)], check=True,
                       env=env, capture_output=True)
        imports = [sys.executable, "-c", "import jax, optimistix, phongfit"]
        at_once = [sys.executable, "-c", "import jax, optimistix, phongfit, os; os._exit(0)"]
        fits = {name: [sys.executable, "-m", "phongfit", *precision, "fit", str(dataset),
                       "--out", str(Path(tmp) / "result.json")]
                for name, precision in (("float64", []), ("float32", ["--float32"]))}
        fits.update({f"{model}, float64": [*fits["float64"], "--model", model]
                     for model in ("ggx", "strauss")})
        first = {}
        for name, fit in fits.items():
            shutil.rmtree(cache, ignore_errors=True)
            first[name] = timed(fit, env)
        for fit in fits.values():  # every fit's caches filled (each first run emptied them)
            timed(fit, env)
        # The warm runs and the imports take turns, round after round, so that the machine's
        # drift over the minutes of the run (this VM's timings wander by up to 2x) falls on
        # each alike.
        runs = {"import": imports, "at once": at_once}
        for name, fit in fits.items():
            runs[f"{name} progress"], runs[f"{name} quiet"] = fit, [*fit, "--quiet"]
        times = {key: [] for key in runs}
        for _ in range(REPEATS):
            for key, command in runs.items():
                times[key].append(timed(command, env))
        rows = [("`python -c \"import jax, optimistix, phongfit\"`", spread(times["import"])),
                ("the same, ending with `os._exit(0)` (no teardown)", spread(times["at once"]))]
        for name, fit in fits.items():
            shutil.rmtree(cache / "phongfit-solves")
            rows += [(f"{name}: first run (empty caches), progress on",
                      f"{first[name]:.2f} | - | -"),
                     (f"{name}: warm, progress on", spread(times[f"{name} progress"])),
                     (f"{name}: warm, `--quiet`", spread(times[f"{name} quiet"])),
                     (f"{name}: XLA cache warm, stored solves removed, progress on",
                      f"{timed(fit, env):.2f} | - | -")]
        split_rows = splits(dataset, env)
        over = {(name, base): statistics.median(times[f"{name} progress"])
                - statistics.median(times[base]) for name in fits for base in ("import",
                                                                                "at once")}
    machine = f"{platform.machine()}, {platform.system()}, {os.cpu_count()} cores, CPU only"
    publish("cli_wall_time", [
        f"# `phongfit fit` wall time, 256x256, 3 lights ({machine})", "",
        "| run | median s | min s | max s |", "|---|---|---|---|",
        *[f"| {name} | {times} |" for name, times in rows], "",
        "Warm, progress on, over the import's median (the import as it is; ending at once): "
        + ", ".join(f"{name} {over[name, 'import']:+.2f} s; {over[name, 'at once']:+.2f} s"
                    for name in fits)
        + f" (medians of {REPEATS} rounds, each running the import and every warm fit once).",
        "", "Where a warm run's time goes: `phongfit.fit` of the dataset in a process with the "
        "same warm caches (s, medians of 3 processes): its first fit, the time spent "
        "reading XLA's compiled programs from the compilation cache (decompressing and "
        "deserialising them; summed over the threads that read them: the stored solves "
        "recorded after a fit's first are read ahead on threads of their own, beside the "
        "fit), and the same fit again in that process (its own work).", "",
        "| fit | first fit | reading compiled programs (all threads) | the same fit again |",
        "|---|---|---|---|", *split_rows])


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--split":
        print(json.dumps(split(sys.argv[2], sys.argv[3], sys.argv[4] == "True")))
    else:
        main()
