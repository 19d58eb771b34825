"""The race's wide look at a bound: each start's first solve in the race of starts stopping
where unit-range parameters within `RACE_ZONE` (0.1) of a bound head past it, held there
while the rest are solved and kept where the bound is the optimum (as `fit` does,
`phongfit.fitting._starts._settled`), against the same race looking within `NEAR_BOUND`
(1e-3) only, as before the wide look, where a start crawled toward the bound on the logistic
map for a hundred evaluations or more.

Counts, not times: each start's solves on the race's coarse subsample, their evaluations
(passes over the subsample through the projection, the tests at a hold included) and the
loss each reaches, both ways; and the race's winner both ways: its loss and the largest
difference of its parameters. The counts do not depend on the machine's load.

Problems: experiment 11's (128² sphere, one directional light per image, noise 0.001, Ia and
IL[0] known), GGX with metallic 0, 0.4 (its truth) and 1, and Strauss with metalness 0 and
0.05 (an optimum inside the wide zone), at 8 and 128 images, in float64 and float32 (each
way and precision in a process of its own).

Writes experiments/results/32_race_wide_bound.md.
Run: `python experiments/32_race_wide_bound.py` (about 15 minutes on 2 cores).
"""

import json
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _results import commit as results_commit  # noqa: E402
from _results import module, publish  # noqa: E402

rounding = module("race_rounding_stop", "31_race_rounding_stop.py")

NOISE = rounding.NOISE
# (label, model, truth's metallic (metalness) or None for experiment 11's own)
CASES = [("ggx, metallic 0", "ggx", 0.0), ("ggx, metallic 0.4", "ggx", None),
         ("ggx, metallic 1", "ggx", 1.0), ("strauss, metalness 0", "strauss", 0.0),
         ("strauss, metalness 0.05", "strauss", 0.05)]
COUNTS = (8, 128)
WAYS = ("wide", "near")


def worker(precision: str, way: str) -> list:
    """Per case and image count: each start's evaluations and loss, and the winner's."""
    import jax

    jax.config.update("jax_enable_x64", precision == "float64")
    import numpy as np

    from phongfit._lookahead import NEAR_BOUND, bound_stopping
    from phongfit._solve import default_tolerances, make_solver
    from phongfit.fitting import _starts

    if way == "near":
        _starts.RACE_ZONE = NEAR_BOUND
    calls, starts_on, settled = rounding.counted_race()

    rows = []
    for label, model, metallic in CASES:
        for count in COUNTS:
            spec, start_data, few = rounding._race_data(model, metallic, count)
            rtol, atol = default_tolerances(start_data.observed.dtype)
            solver = bound_stopping(make_solver("lm", max(rtol, 1e-6), max(atol, 1e-8)))
            row = dict(label=label, count=count, starts=[], ends=[])
            for start in starts_on(spec, start_data, few):
                settled(spec, start, start_data, solver)  # compiles
                jax.effects_barrier()
                calls.clear()
                phi, loss = settled(spec, start, start_data, solver)
                jax.effects_barrier()
                row["starts"].append((len(calls), float(loss)))
                row["ends"].append(np.asarray(phi, float).tolist())
            rows.append(row)
    return rows


def main() -> None:
    lines = [f"# The race's wide look at a bound (commit {results_commit()})", "",
             f"Experiment 11's problems (128² sphere, one directional light per image, noise "
             f"{NOISE:g}, Ia and IL[0] known). Each start of the race, solved on the race's "
             "coarse subsample as `fit` does: its evaluations (passes over the subsample "
             "through the projection, the tests at a hold included) and the loss it reaches, "
             "with the first solve looking for a bound within 0.1 of it (`RACE_ZONE`, as fit "
             "does) / within 1e-3 only (`NEAR_BOUND`, before); the winner's loss both ways "
             "and the largest difference of its parameters.", "",
             "| problem | precision | images | evaluations, per start | evaluations in all | "
             "end losses, per start | winner's loss | winner's parameter difference |",
             "|---|---|---|---|---|---|---|---|"]
    for precision in ("float64", "float32"):
        runs = []
        for way in WAYS:
            done = subprocess.run([sys.executable, __file__, "--worker", precision, way],
                                  capture_output=True, text=True)
            if done.returncode != 0:
                raise SystemExit(f"{precision} {way}: {done.stderr.strip().splitlines()[-1]}")
            runs.append(json.loads(done.stdout))
        for wide, near in zip(*runs):
            pairs = list(zip(wide["starts"], near["starts"]))
            winners = [min(range(len(r["starts"])), key=lambda k, r=r: r["starts"][k][1])
                       for r in (wide, near)]
            losses = [r["starts"][k][1] for r, k in zip((wide, near), winners)]
            difference = max(abs(a - b) for a, b in zip(wide["ends"][winners[0]],
                                                         near["ends"][winners[1]]))
            lines.append(
                f"| {wide['label']} | {precision} | {wide['count']} | "
                + ", ".join(f"{a[0]} / {b[0]}" for a, b in pairs) + " | "
                + f"{sum(a[0] for a, _ in pairs)} / {sum(b[0] for _, b in pairs)} | "
                + ", ".join(f"{a[1]:.9g} / {b[1]:.9g}" for a, b in pairs)
                + f" | {losses[0]:.12g} / {losses[1]:.12g} | {difference:.1e} |")
    publish("32_race_wide_bound", lines)


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--worker":
        print(json.dumps(worker(*sys.argv[2:4])))
    else:
        main()
