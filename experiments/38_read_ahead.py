"""Reading a fit's later stored solves ahead (as `phongfit` does,
`phongfit.fitting._stored.one_fit`), against reading each when it is called (before).

A warm `phongfit fit` reads its compiled programs back from the compilation cache, and
XLA's deserialising of a program takes one core for a time that grows with its size: for
GGX, most of what a warm run adds to the import (experiment 05). Each fit records its
first stored solve under a key of its arguments, and the solves it called after it (GGX's
and Strauss's polishes at a bound, the simpler Phong fit they are compared with) beside the
first; a later fit of the same record reads them all back on two threads of their own
while it prepares its data and runs.

This experiment times `phongfit fit` on experiment 05's dataset (256², 3 lights) from
process start to exit, warm (the compilation cache, the stored solves and their records
filled by earlier runs), progress on, float64, both ways, for Phong, GGX and Strauss (GGX
and Strauss compared with the simpler Phong fit, as every such CLI fit is), beside
`python -c "import jax, optimistix, phongfit"`. Each way runs the CLI through the same
wrapper (`--cli`), the earlier way with the read-ahead switched off. Medians of `ROUNDS`
rounds, each running the import and every fit once each way, so that the machine's drift
falls on all alike; and, as this machine's timings wander by up to 2x within minutes, the
median of each round's difference between the two ways and in how many rounds the read-ahead
was the faster.

Writes experiments/results/38_read_ahead.md.
Run: `python experiments/38_read_ahead.py` (about 10 minutes on 2 cores).
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _results import cli_in_turns, cli_turn_lines, publish  # noqa: E402
from _results import commit as results_commit  # noqa: E402

ROUNDS = 11
MODELS = ("phong", "ggx", "strauss")
WAYS = ("read ahead (as phongfit does)", "each read when called (before)")


def cli(way: str, argv) -> None:
    """`phongfit` with `argv`, the read-ahead switched off for the earlier way."""
    from phongfit import _cli
    from phongfit.fitting import _stored

    if way == "before":
        _stored._read_ahead = lambda folder, key, itself=False: None
    sys.argv = ["phongfit", *argv]
    _cli.run()  # as the `phongfit` program: it ends the process at once


def main() -> None:
    commit = results_commit()
    times, _ = cli_in_turns(__file__, MODELS, ROUNDS)
    publish("38_read_ahead", [
        f"# Reading a fit's later stored solves ahead (commit {commit})", "",
        "`phongfit fit` on 256², 3 lights, float64, progress on, warm (compilation cache, "
        "stored solves and their records filled), from process start to exit.", "",
        *cli_turn_lines(times, MODELS, WAYS, "the read-ahead")])


if __name__ == "__main__":
    if sys.argv[1:2] == ["--cli"]:
        cli(sys.argv[2], sys.argv[3:])
    main()
