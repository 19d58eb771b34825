"""Which of GGX's and Strauss's starts reach the optimum: could the fit refine fewer?

GGX and Strauss refine every start (GGX: its grid of metallic values, one or two starts per
value, and the Fresnel start, with the grid at metallic 0, 0.35, 0.7 and 1 as it was before
the fit kept 0.7 and 1 alone; Strauss: its grid of metalness values) on the start's subsample
and keep the best; that refinement is most of their fit's time (experiment 11). This
experiment refines each start alone, as the fit does (the same data, subsample, solver,
tolerances and step limit), on experiment 10's random single-image problems and experiment
20's random 16-image ones, and records for each start whether it reaches the optimum (its
RMS residual on the subsample below `REACHES` of the data's: the problems are noise-free, so
the optimum's is 0; the final solve on every pixel then finishes from it), how many steps it
took and how long. For sets of the starts (a policy: the fit refines those only) it counts
the problems that some start of the set solves, and the steps the set costs.

Writes experiments/results/21_which_start_wins.md, and every start's record to
experiments/results/21_which_start_wins.json.
Run: `python experiments/21_which_start_wins.py [SINGLE [MANY]]` (problems per model and
set, default 500 and 30; about 40 minutes on 2 cores).
"""

import importlib.util
import json
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import equinox as eqx  # noqa: E402
import numpy as np  # noqa: E402

import phongfit as pf  # noqa: E402
from phongfit._data import flat_views  # noqa: E402
from phongfit._solve import default_tolerances, make_solver, solve_from  # noqa: E402
from phongfit.fitting._observe import as_images, lights_per_image  # noqa: E402
from phongfit.fitting._starts import coarse, refine_steps  # noqa: E402
from phongfit.fitting._views import fit_data  # noqa: E402
from phongfit.models import NormalEquations, _ggx  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from _results import RESULTS, publish  # noqa: E402
from _results import commit as results_commit  # noqa: E402


def _load(name: str, file: str):
    spec = importlib.util.spec_from_file_location(name, Path(__file__).parent / file)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# The grid this experiment judges: GGX's former one (the fit keeps 0.7 and 1 since 3ee4e51,
# on this experiment's run of d9fdc91), so that every set of the policies below can be read.
_ggx.METALLIC_GRID = (0.0, 0.35, 0.7, 1.0)
convergence = _load("convergence", "10_global_convergence.py")
many = _load("many", "20_start_subsample.py")
# Experiment 10's criterion for the final fit. (The run of d9fdc91 used 1e-4, and counted
# starts that the final solve did not finish from: GGX seed 413's 0.7 starts, at 4e-5.)
REACHES = 1e-6
MAX_STEPS = 1024  # `fit`'s default


def problems(model: str, kind: str, count: int):
    """`(scene, images, lights, known)` of each of experiment 10's (`single`) or 20's
    (`many`) problems."""
    for seed in range(count):
        if kind == "single":
            scene, image, known, _ = convergence.problem(model, seed)
            yield scene, [image], None, known
        else:
            scene, images, known, _ = many.problem(model, seed)
            yield scene, images, [[k] for k in range(len(images))], known


@eqx.filter_jit
def _starts(spec, start_data):
    return spec.starts(flat_views(start_data))


@eqx.filter_jit
def _refine(spec, start, start_data, solver):
    """As `best_start` refines a start: on the coarse subsample, then on the start's."""
    normal_fn = NormalEquations(spec)
    bounds = spec.bounds(start_data.num_lights)
    thin, limit = coarse(start_data), refine_steps(start_data, MAX_STEPS)
    phi, _, steps = solve_from(start, thin, solver, max_steps=limit, normal_fn=normal_fn,
                               bounds=bounds)
    if thin is not start_data:
        phi, _, more = solve_from(phi, start_data, solver, max_steps=limit,
                                  normal_fn=normal_fn, bounds=bounds)
        steps = steps + more
    return normal_fn(phi, start_data)[2], steps


def refined(model: str, scene, images, lights, known):
    """Per start `(relative rms, steps, seconds)` of its refinement on the subsample, as
    `fit` refines it (each timed after a first call that compiles it)."""
    spec = pf.get_model(model)
    num_lights = scene.num_lights
    images = as_images(images, scene.gbuffer.shape)
    values, free = spec.parse_known(known, num_lights)
    _, start_data, _, _ = fit_data(spec, scene, images,
                                   lights_per_image(lights, len(images), num_lights), values,
                                   free, None, None, spec.ties(known, num_lights), None)
    rtol, atol = default_tolerances(start_data.observed.dtype)
    loose = make_solver("lm", max(rtol, 1e-6), max(atol, 1e-8))
    weight = np.broadcast_to(np.asarray(start_data.weight), start_data.observed.shape)
    energy = float(np.sum(weight * np.asarray(start_data.observed) ** 2))
    out = []
    for start in np.asarray(_starts(spec, start_data)):
        jax.block_until_ready(_refine(spec, start, start_data, loose))
        begin = time.perf_counter()
        ssr, steps = jax.block_until_ready(_refine(spec, start, start_data, loose))
        seconds = time.perf_counter() - begin
        ratio = float(np.sqrt(max(float(ssr), 0.0) / energy)) if np.isfinite(ssr) else np.inf
        out.append((ratio, int(steps), seconds))
    return out


def labels(model: str, count: int) -> list[str]:
    """What each of `count` starts is: its grid value (and variant), or the Fresnel start."""
    if model == "ggx":
        grid = _ggx.METALLIC_GRID
        per = (count - 1) // len(grid)
        names = [f"m {m:g}" + ("" if per == 1 else (" factored", " alternated")[v])
                 for m in grid for v in range(per)]
        return [*names, "fresnel"]
    from phongfit.models._strauss import GRID_M as grid
    per = count // len(grid)
    return [f"m {m:g}" + ("" if per == 1 else (" factored", " alternated")[v])
            for m in grid for v in range(per)]


def policies(model: str) -> dict:
    """Sets of starts by what they keep (a start's label minus its variant)."""
    def grid(label):
        return label.split(" ")[1] if label.startswith("m ") else label

    if model == "ggx":
        sets = {"all (as now)": None, "grid only (before the Fresnel start)": {"0", "0.35",
                                                                                "0.7", "1"},
                "fresnel only": {"fresnel"}, "fresnel + m 0": {"fresnel", "0"},
                "fresnel + m 0, 1": {"fresnel", "0", "1"},
                "fresnel + m 0.7, 1": {"fresnel", "0.7", "1"},
                "fresnel + m 0, 0.35": {"fresnel", "0", "0.35"}}
    else:
        from phongfit.models._strauss import GRID_M
        values = [f"{m:g}" for m in GRID_M]
        sets = {"all (as now)": None, **{f"m {v} only": {v} for v in values},
                **{f"all but m {v}": set(values) - {v} for v in values}}
    return {name: (lambda label, keep=keep: keep is None or grid(label) in keep)
            for name, keep in sets.items()}


def main(single: int, count_many: int) -> None:
    commit = results_commit()
    lines = [f"# Which start wins (commit {commit})", "",
             f"Each start refined alone on the fit's subsample, as `fit` refines it; a start "
             f"reaches the optimum when its RMS residual there is below {REACHES:g} of the "
             f"data's. Single: experiment 10's first {single} problems (32², 1-4 lights); "
             f"many: experiment 20's first {count_many} (64², 16 images of one light each). "
             "Noise-free, float64. Steps and seconds are of the refinements the set "
             "keeps, summed over the problems (seconds after a first call that compiled).",
             "", "| model | problems | starts refined | problems solved | steps | seconds |",
             "|---|---|---|---|---|---|"]
    per_start, raw = [], {}
    for model in ("ggx", "strauss"):
        for kind, count in (("single", single), ("many", count_many)):
            records = []
            for seed, problem in enumerate(problems(model, kind, count)):
                record = refined(model, *problem)
                records.append(record)
                print(f"{model} {kind} {seed}: " + ", ".join(
                    f"{r:.0e}/{s}" for r, s, _ in record), flush=True)
            raw[f"{model} {kind}"] = records
            names = labels(model, len(records[0]))
            for name, keep in policies(model).items():
                solved = steps = seconds = 0
                for record in records:
                    kept = [r for label, r in zip(labels(model, len(record)), record)
                            if keep(label)]
                    solved += any(r[0] < REACHES for r in kept)
                    steps += sum(r[1] for r in kept)
                    seconds += sum(r[2] for r in kept)
                lines.append(f"| {model} | {kind} | {name} | {solved} of {count} | {steps} | "
                             f"{seconds:.1f} |")
            for i, name in enumerate(names):
                alone = [r[i] for r in records if len(r) == len(names)]
                per_start.append(f"| {model} | {kind} | {name} | "
                                 f"{sum(r[0] < REACHES for r in alone)} of {len(alone)} | "
                                 f"{sum(r[1] for r in alone)} | "
                                 f"{sum(r[2] for r in alone):.1f} |")
    lines += ["", "Each start alone (problems with the most starts: where every intensity is "
              "known a grid value has one start, not two):", "",
              "| model | problems | start | reaches the optimum | steps | seconds |",
              "|---|---|---|---|---|---|", *per_start]
    publish("21_which_start_wins", lines)
    # Every start's (relative rms, steps, seconds), to read at another threshold.
    (RESULTS / "21_which_start_wins.json").write_text(json.dumps({"commit": commit, **raw}))


if __name__ == "__main__":
    arguments = [int(a) for a in sys.argv[1:]]
    main(*(arguments + [500, 30][len(arguments):]))
