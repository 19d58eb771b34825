"""The race of starts at a bound: each start's solve on the coarse subsample stopping near a
bound of a unit-range parameter that it heads for, held there while the rest are solved
(as `fit` does), against the race that crawls toward the bound (before).

A start heading for a dielectric's metallic = 0 in GGX crawled there for hundreds of steps
on the logistic map (`phongfit._lookahead`, `phongfit.fitting._starts._settled`). The way
before is rebuilt by the race's old solve: optimistix's Levenberg-Marquardt from each start,
without the bound stop or the hold.

Problems: experiment 11's (128² sphere, one directional light per image, noise 0.001, Ia and
IL[0] known) for GGX with metallic 0 (a dielectric, the most common real material; at 8 and
128 images, the rest at 8), 1 (a metal) and 0.4 (its own truth: a control, where no start's
end is near a bound of metallic), and for Strauss with metalness 0; GGX with metallic 0 and
every intensity known (its race then solves for every parameter, without the projection);
and experiment 29's Phong sphere (256², 3 lights, noise-free) fitted with GGX. Each way runs
in a process of its own, the way run first alternating between problems, as in experiment 29
(`29_bound_stop.py`, whose worker this runs); each process times the median of 3 warm fits
(one where a fit takes over 20 s).

Writes experiments/results/30_race_at_bound.md.
Run: `python experiments/30_race_at_bound.py` (about 25 minutes on 2 cores).
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _results import module  # noqa: E402

bound_stop = module("bound_stop", "29_bound_stop.py")

MODES = ("stop and hold at the bound (as fit does)", "crawl (before)")
# (label, model, truth's metallic (metalness) or None, precision, image counts (None: the
# Phong sphere)[, every intensity known: the race over every parameter, not projected])
CASES = [("ggx, metallic 0", "ggx", 0.0, "float64", (8, 128)),
         ("ggx, metallic 0, every intensity known", "ggx", 0.0, "float64", (8,), True),
         ("ggx, metallic 0", "ggx", 0.0, "float32", (8,)),
         ("ggx, metallic 1", "ggx", 1.0, "float64", (8,)),
         ("ggx, metallic 0.4", "ggx", None, "float64", (8,)),
         ("strauss, metalness 0", "strauss", 0.0, "float64", (8,)),
         ("ggx on a phong sphere", "ggx", None, "float64", None),
         ("ggx on a phong sphere", "ggx", None, "float32", None)]


def _before():
    from phongfit.fitting import _starts

    def crawl(start, data, solver, max_steps, normal_fn, bounds, loss, project=None):
        if project is None:
            phi = _starts.solve_from(start, data, solver, max_steps=max_steps,
                                     normal_fn=normal_fn, bounds=bounds)[0]
            return phi, loss(phi)
        phi = _starts.solve_from(start, project.reduced(data, start), solver,
                                 max_steps=max_steps, normal_fn=project, bounds=bounds)[0]
        phi = project.best(phi, data)[0]
        return phi, loss(phi)

    _starts.bound_stopping = lambda solver: solver
    _starts._settled = crawl


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--worker":
        import json

        print(json.dumps(bound_stop.worker(*sys.argv[2:4], cases=CASES, modes=MODES,
                                           before=_before)))
    else:
        bound_stop.main(CASES, MODES, "30_race_at_bound", "The race of starts at a bound",
                        __file__)
