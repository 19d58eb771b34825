"""The starts' golden section with its cost once in the program (as `fit` does,
`phongfit._start.golden_section`), against the golden section that evaluated its first two
points before its loop (before).

Every model's starts search a shape parameter (the Phong family's h, GGX's roughness,
Strauss's smoothness) by a grid and golden section, and GGX's and Strauss's also search
their colour with known intensities the same way. Each of the search's costs is a linear
fit over the subsample with its pseudo-inverse (a Cholesky factor and an
eigen-decomposition to fall back on). Before, a golden section evaluated its first two
interior points before its loop and each step's point in it: its cost was compiled three
times. Now rounds 0 and 1 of the loop evaluate those two points, and the cost is in the
program once. The points evaluated, and their order, are the same. A warm process reads
the compiled fit back from the compilation cache, and XLA's deserialising of it grows with
the program (experiment 05: reading GGX's programs was most of what a warm run adds).

- Size: `jit(_solve)` compiled for experiment 11's problems (128² sphere, noise `NOISE`,
  Ia and IL[0] known) of 1 image of three lights and 8 images of one light, Phong, GGX
  and Strauss, float64 and float32, both ways in one process per (model, precision): fused
  kernels and instructions in the optimised HLO, the serialised executable, XLA's compile
  time and the time to load the serialised executable (median of 3), and the largest
  difference between the two ways' fitted parameters.
- Convergence: experiment 22's problems (experiment 20's 64² shapes, 16 images of one
  directional light each, Ia and IL[0] known, noise `NOISE`), GGX and Strauss, float64:
  in how many both ways reach the same optimum, and the largest parameter difference.

Writes experiments/results/37_golden_one_cost.md.
Run: `python experiments/37_golden_one_cost.py [PROBLEMS]` (default 30 per model; about
30 minutes on 2 cores).
"""

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _results import commit as results_commit  # noqa: E402
from _results import (  # noqa: E402
    convergence_lines,
    noisy_same_optimum,
    publish,
    scale_cases,
    solve_size,
    worker_pairs,
)

NOISE = 1e-3
SAME = 1e-9
MODES = ("cost once in the loop (as fit does)", "first two points before the loop (before)")
SIZE_PROBLEMS = ((1, 3), (8, 1))  # (images, lights on in each)
SIZE_CASES = tuple((model, precision) for model in ("phong", "ggx", "strauss")
                   for precision in ("float64", "float32"))


def _golden_before(cost, low, high, steps):
    """The golden section as it was before (its first two points before its loop)."""
    import jax
    import jax.numpy as jnp

    from phongfit._start import _INV_PHI

    def step(_, state):
        low, high, left, right, f_left, f_right = state
        keep_left = f_left < f_right
        low, high = jnp.where(keep_left, low, left), jnp.where(keep_left, right, high)
        probe = jnp.where(keep_left, high - _INV_PHI * (high - low),
                          low + _INV_PHI * (high - low))
        f_probe = cost(probe)
        return (low, high,
                jnp.where(keep_left, probe, right), jnp.where(keep_left, left, probe),
                jnp.where(keep_left, f_probe, f_right), jnp.where(keep_left, f_left, f_probe))

    left = high - _INV_PHI * (high - low)
    right = low + _INV_PHI * (high - low)
    state = (low, high, left, right, cost(left), cost(right))
    _, _, left, right, f_left, f_right = jax.lax.fori_loop(0, steps, step, state)
    return jnp.where(f_left < f_right, left, right), jnp.minimum(f_left, f_right)


def use(mode: str) -> None:
    """Every module that calls the golden section calls this way's (compiled fits dropped,
    so that none made the other way is reused)."""
    import jax

    import phongfit._start as start_module
    import phongfit.models._linear_start as linear_start
    import phongfit.models._strauss as strauss

    now = getattr(start_module, "_golden_now", start_module.golden_section)
    start_module._golden_now = now
    chosen = now if mode == MODES[0] else (
        lambda cost, low, high, steps=start_module.GOLDEN_STEPS:
        _golden_before(cost, low, high, steps))
    for each in (start_module, linear_start, strauss):
        each.golden_section = chosen
    jax.clear_caches()


def size_worker(model: str, precision: str) -> list:
    """Per problem of `SIZE_PROBLEMS` and way of `MODES`: `_results.solve_size`'s figures
    and the fitted parameters, in this process."""
    rows = []
    for count, per_image in SIZE_PROBLEMS:
        for _, fit, vector in scale_cases(model, precision, [count], NOISE, per_image):
            for mode in MODES:
                use(mode)
                result, size, _, _ = solve_size(fit)
                rows.append({"count": count, "per_image": per_image, "mode": mode,
                             "params": vector(result), **size})
    return rows


def size_lines() -> list:
    lines = ["## Size: experiment 11's problems", "",
             f"`jit(_solve)` for experiment 11's problems (noise {NOISE:g}), both ways in one "
             "process per model and precision. Fused kernels and instructions in the "
             "optimised HLO; the serialised executable (MB); XLA's compile (s); loading the "
             "serialised executable (s, median of 3: what a warm process's read of it from "
             "the compilation cache costs, less decompressing); the largest difference of "
             "any fitted parameter between the two ways. Each cell: now / before.", "",
             "| model | precision | images x lights | fused kernels | instructions | "
             "executable (MB) | compile (s) | load (s) | parameter difference |",
             "|---|---|---|---|---|---|---|---|---|"]
    for model, precision, count, per_image, now, old in worker_pairs(
            __file__, SIZE_CASES, SIZE_PROBLEMS, MODES):
        gap = max(abs(a - b) for a, b in zip(now["params"], old["params"]))
        lines.append(
            f"| {model} | {precision} | {count} x {per_image} | {now['fusions']} / "
            f"{old['fusions']} | {now['instructions']} / {old['instructions']} | "
            f"{now['bytes'] / 1e6:.2f} / {old['bytes'] / 1e6:.2f} | "
            f"{now['compile_s']:.1f} / {old['compile_s']:.1f} | {now['load_s']:.2f} / "
            f"{old['load_s']:.2f} | {gap:.1e} |")
        print(lines[-1], file=sys.stderr, flush=True)
    return lines + [""]


def main(count: int) -> None:
    commit = results_commit()
    lines = [f"# The golden section's cost once in the program (commit {commit})", "",
             *size_lines()]
    rows, differ = noisy_same_optimum(count, MODES, use, NOISE, SAME, "cost once")
    lines += convergence_lines(count, rows, differ, "golden section",
                               ("cost once", "before"), NOISE, SAME)
    publish("37_golden_one_cost", lines)


if __name__ == "__main__":
    if sys.argv[1:2] == ["--size-worker"]:
        print(json.dumps(size_worker(*sys.argv[2:4])))
        raise SystemExit
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 30)
