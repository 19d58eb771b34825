"""Stored solves exported without their Python source frames (as `phongfit` does,
`phongfit.fitting._stored._no_locations`), against exported with them (before).

A later process lowers each stored solve's call before it can read XLA's program for it
from the compilation cache, and the lowering parses the export's whole module, locations
included: by default each operation names up to 100 frames of the trace that made it. This
experiment takes experiment 38's measure, warm `phongfit fit` on experiment 05's dataset
(256², 3 lights, float64, progress on) from process start to exit, Phong, GGX and Strauss,
both ways in turns beside the import, each way with a cache folder of its own (the two store
different files under the same keys); and for each way's folder the stored solves' bytes,
their modules' text, and the seconds a fresh process takes to lower them all (the median of
`LOWERINGS` processes, the solves one after another in each), and whether each model's
fitted parameters are the same both ways.

Writes experiments/results/39_export_locations.md.
Run: `python experiments/39_export_locations.py` (about 12 minutes on 2 cores).
"""

import json
import statistics
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _results import cli_in_turns, cli_turn_lines, publish  # noqa: E402
from _results import commit as results_commit  # noqa: E402

ROUNDS = 11
LOWERINGS = 5
MODELS = ("phong", "ggx", "strauss")
WAYS = ("no source frames (as phongfit does)", "with source frames (before)")


def cli(way: str, argv) -> None:
    """`phongfit` with `argv`, exporting with the source frames for the earlier way."""
    import contextlib

    from phongfit import _cli
    from phongfit.fitting import _stored

    if way == "before":
        _stored._no_locations = contextlib.nullcontext
    sys.argv = ["phongfit", *argv]
    _cli.run()  # as the `phongfit` program: it ends the process at once


def lowering(folder: str) -> None:
    """Print `(seconds, text characters)` of lowering every stored solve in `folder`, one
    after another, in this process."""
    import time

    import jax

    jax.config.update("jax_enable_x64", True)
    seconds, text = 0.0, 0
    for path in sorted(Path(folder, "phongfit-solves").glob("*.jaxexport")):
        exported = jax.export.deserialize(bytearray(path.read_bytes()))
        types = [jax.ShapeDtypeStruct(a.shape, a.dtype, weak_type=a.weak_type)
                 for a in exported.in_avals]
        begin = time.perf_counter()
        jax.jit(exported.call).trace(*types).lower()
        seconds += time.perf_counter() - begin
        text += len(exported.mlir_module())
    print(json.dumps([seconds, text]))


def inspect(folder: Path) -> dict:
    runs = [json.loads(subprocess.run(
        [sys.executable, __file__, "--lowering", str(folder)], check=True,
        capture_output=True, text=True).stdout.splitlines()[-1]) for _ in range(LOWERINGS)]
    return {"lowering": statistics.median(r[0] for r in runs), "text": runs[0][1]}


def main() -> None:
    commit = results_commit()
    times, found = cli_in_turns(__file__, MODELS, ROUNDS, separate=True, inspect=inspect)
    same = [m for m in MODELS if found["now"]["params"][m] == found["before"]["params"][m]]
    publish("39_export_locations", [
        f"# Stored solves exported without their source frames (commit {commit})", "",
        "`phongfit fit` on 256², 3 lights, float64, progress on, warm (compilation cache, "
        "stored solves and their records filled; each way a folder of its own), from process "
        "start to exit.", "",
        *cli_turn_lines(times, MODELS, WAYS, "no source frames"), "",
        "Each way's folder after the runs: the stored solves of the three models (the "
        "simpler Phong fit's among them), their modules' text, and lowering them all in a "
        f"fresh process (median of {LOWERINGS} processes).", "",
        "| way | stored solves (kB) | their text (MB) | lowering them (s) | folder (MB) |",
        "|---|---|---|---|---|",
        *(f"| {label} | {found[way]['exports'] / 1e3:.0f} | "
          f"{found[way]['inspect']['text'] / 1e6:.2f} | "
          f"{found[way]['inspect']['lowering']:.2f} | {found[way]['all'] / 1e6:.1f} |"
          for way, label in zip(("now", "before"), WAYS)), "",
        f"Fitted parameters the same both ways (to the last digit of the result files): "
        f"{len(same)} of {len(MODELS)} models ({', '.join(same) or 'none'})."])


if __name__ == "__main__":
    if sys.argv[1:2] == ["--cli"]:
        cli(sys.argv[2], sys.argv[3:])
    if sys.argv[1:2] == ["--lowering"]:
        lowering(sys.argv[2])
        sys.exit(0)
    main()
