"""The race's rounding stop: the evaluations of the race of starts with its solves stopping
where the Gauss-Newton step from a point just accepted predicts a fall of |r|^2 that rounding
cannot show (`phongfit._lookahead.RaceLM`, as `fit` does), against the race before, whose
solves went on until optimistix's own test (with the bound stop and hold: `BoundStopLM`).

Counts, not times: each start's solves on the race's coarse subsample (`_starts._settled`,
the stop and hold at a bound included), their evaluations (passes over the subsample) and the
loss each reaches, both ways, and the race's winner both ways: its loss and the largest
difference of its parameters. The counts do not depend on the machine's load.

Problems: experiment 11's (128² sphere, one directional light per image, noise 0.001, Ia and
IL[0] known), GGX with metallic 0 (a dielectric), 0.4 (its truth) and 1 (a metal), and
Strauss with metalness 0, at 8 and 128 images, in float64 and float32 (each precision in a
process of its own).

Writes experiments/results/31_race_rounding_stop.md.
Run: `python experiments/31_race_rounding_stop.py` (about 10 minutes on 2 cores).
"""

import json
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _results import commit as results_commit  # noqa: E402
from _results import module, publish  # noqa: E402

NOISE = 1e-3
# (label, model, truth's metallic (metalness) or None for experiment 11's own)
CASES = [("ggx, metallic 0", "ggx", 0.0), ("ggx, metallic 0.4", "ggx", None),
         ("ggx, metallic 1", "ggx", 1.0), ("strauss, metalness 0", "strauss", 0.0)]
COUNTS = (8, 128)


def _race_data(model, metallic, count):
    """`(spec, start_data, few)` of experiment 11's problem, as `fit` makes them."""
    import dataclasses

    import phongfit as pf
    from phongfit.fitting._observe import as_images, lights_per_image, usable_mask
    from phongfit.fitting._starts import start_lights
    from phongfit.fitting._views import fit_data

    many = module("many_images", "11_many_images.py")
    if metallic is not None:
        truth = many._truth
        field = "metallic" if model == "ggx" else "m"
        many._truth = lambda *a: dataclasses.replace(truth(*a), **{field: metallic})
    scene, images, lights, known, _ = many.problem(model, count, 1, NOISE)
    spec, num_lights = pf.get_model(model), scene.num_lights
    images = as_images(images, scene.gbuffer.shape)
    lights_on = lights_per_image(lights, len(images), num_lights)
    values, free = spec.parse_known(known, num_lights)
    ties = spec.ties(known, num_lights)
    usable = usable_mask(None, scene.gbuffer.shape, len(images))
    start_data = fit_data(spec, scene, images, lights_on, values, free, usable, None, ties,
                          None)[1]
    return spec, start_data, start_lights(spec, lights_on, free, ties, None)


def counted_race():
    """`(calls, starts_on, settled)`: a list that gets one entry per evaluation of the
    projected problem (a pass over the race's coarse subsample; the race's losses call the
    model's own normal equations), the model's starts on the start's data, and one start's
    solves in the race as `fit` makes them (`_starts._settled`), counting into `calls`.
    Call it after the precision is set."""
    import equinox as eqx
    import jax

    from phongfit._project import projection
    from phongfit.fitting import _starts
    from phongfit.models import NormalEquations

    calls = []

    class Counted(eqx.Module):
        """The whole problem's normal equations, counting each call: one per evaluation of
        the projected problem (the race's losses call the model's own)."""

        inner: eqx.Module

        def __call__(self, phi, data):
            jax.debug.callback(lambda: calls.append(1))
            return self.inner(phi, data)

        def lights_only(self, phi, data):
            return self.inner.lights_only(phi, data)

    @eqx.filter_jit
    def starts_on(spec, start_data, few):
        project = projection(spec, start_data, NormalEquations(spec))
        return _starts.starts_of(spec, start_data, few, project)

    @eqx.filter_jit
    def settled(spec, start, start_data, solver):
        normal_fn = NormalEquations(spec)
        bounds = spec.bounds(start_data.num_lights)
        thin = _starts.coarse(start_data, _starts.COARSE_VALUES, spec.highlight)
        project = projection(spec, start_data, Counted(normal_fn))
        return _starts._settled(start, thin, solver, _starts.refine_steps(start_data, 1024),
                                normal_fn, bounds, project)

    return calls, starts_on, settled


def worker(precision: str) -> list:
    """Per case and image count: each start's evaluations and loss both ways, and the
    winners'."""
    import jax

    jax.config.update("jax_enable_x64", precision == "float64")
    import numpy as np

    from phongfit._lookahead import BoundStopLM, bound_stopping
    from phongfit._solve import default_tolerances, make_solver

    calls, starts_on, settled = counted_race()
    rows = []
    for label, model, metallic in CASES:
        for count in COUNTS:
            spec, start_data, few = _race_data(model, metallic, count)
            rtol, atol = default_tolerances(start_data.observed.dtype)
            loose = make_solver("lm", max(rtol, 1e-6), max(atol, 1e-8))
            solvers = (bound_stopping(loose),
                       BoundStopLM(loose.rtol, loose.atol, loose.norm,
                                   loose.descent.linear_solver))
            starts = starts_on(spec, start_data, few)
            row = dict(label=label, count=count, starts=[])
            ends = [[], []]
            for start in starts:
                entry = []
                for way, solver in enumerate(solvers):
                    settled(spec, start, start_data, solver)  # compiles
                    jax.effects_barrier()
                    calls.clear()
                    phi, loss = settled(spec, start, start_data, solver)
                    jax.effects_barrier()
                    ends[way].append((float(loss), np.asarray(phi, float)))
                    entry.append((len(calls), float(loss)))
                row["starts"].append(entry)
            winners = [min(e, key=lambda x: x[0] if np.isfinite(x[0]) else np.inf)
                       for e in ends]
            row["winner"] = [w[0] for w in winners]
            row["difference"] = float(np.max(np.abs(winners[0][1] - winners[1][1])))
            rows.append(row)
    return rows


def main() -> None:
    lines = [f"# The race's rounding stop (commit {results_commit()})", "",
             f"Experiment 11's problems (128² sphere, one directional light per image, noise "
             f"{NOISE:g}, Ia and IL[0] known). Each start of the race, solved on the race's "
             "coarse subsample as `fit` does (the stop and hold at a bound included): its "
             "evaluations (passes over the subsample) and the loss it reaches, with the "
             f"rounding stop / without it (before); the winner's loss both ways and the "
             "largest difference of its parameters.", "",
             "| problem | precision | images | evaluations, per start | evaluations in all | "
             "end losses, per start | winner's loss | winner's parameter difference |",
             "|---|---|---|---|---|---|---|---|"]
    for precision in ("float64", "float32"):
        done = subprocess.run([sys.executable, __file__, "--worker", precision],
                              capture_output=True, text=True)
        if done.returncode != 0:
            raise SystemExit(f"{precision}: {done.stderr.strip().splitlines()[-1]}")
        for row in json.loads(done.stdout):
            evaluations = ", ".join(f"{a[0]} / {b[0]}" for a, b in row["starts"])
            total = [sum(s[way][0] for s in row["starts"]) for way in (0, 1)]
            losses = ", ".join(f"{a[1]:.9g} / {b[1]:.9g}" for a, b in row["starts"])
            lines.append(f"| {row['label']} | {precision} | {row['count']} | {evaluations} | "
                         f"{total[0]} / {total[1]} | {losses} | {row['winner'][0]:.12g} / "
                         f"{row['winner'][1]:.12g} | {row['difference']:.1e} |")
    publish("31_race_rounding_stop", lines)


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--worker":
        print(json.dumps(worker(sys.argv[2])))
    else:
        main()
