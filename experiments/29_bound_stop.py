"""The bound stop: the fit's solves on every pixel ending where the only parameters left to
move head past a bound of their range, against solves that crawl toward it (before).

A unit-range parameter is solved for on the logistic map, whose slope vanishes toward 0 and
1; where the data want it at or past a bound (a dielectric's metallic = 0 in GGX), the
Levenberg-Marquardt solves crawl toward it for hundreds of steps (`phongfit._lookahead`).
The fit's solve on every pixel and its polishes stop there now (the race of starts and their
refinement on a subsample still crawl). The way before is rebuilt by a bound stop that never
fires (its test patched to False).

Problems: experiment 11's (128² sphere, one directional light per image, noise 0.001, Ia and
IL[0] known) for GGX with metallic 0 (a dielectric) and with metallic 0.4 (its own truth,
where nothing heads for a bound: the two ways must be the same fit), and for Strauss (its
truth has metalness 0); and a Phong sphere (`phongfit synth sphere --lights 3 --size 256`,
noise-free) fitted with GGX, which heads for metallic 0 and a colour channel at 1. Each way runs
in a process of its own, one after the other, the way run first alternating between
problems; each process times the median of 3 warm fits (one where a fit takes over 20 s).
Recorded: the fit's time, over rendering its images, its RMS residual both ways, the largest
parameter difference, and the steps (the solves on every pixel: the fit and the polishes that
settle a bound).

Writes experiments/results/29_bound_stop.md.
Run: `python experiments/29_bound_stop.py` (about 15 minutes on 2 cores).
"""

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _results import commit as results_commit  # noqa: E402
from _results import median_time, module, publish  # noqa: E402

NOISE = 1e-3
MODES = ("bound stop (as fit does)", "crawl to the bound (before)")
# (label, model, truth's metallic or None, precision, image counts; None: the Phong dataset)
CASES = [("ggx on a phong sphere", "ggx", None, "float64", None),
         ("ggx, metallic 0", "ggx", 0.0, "float64", (8,)),
         ("ggx, metallic 0.4", "ggx", None, "float64", (8, 128)),
         ("strauss, metalness 0", "strauss", None, "float64", (8,)),
         ("ggx on a phong sphere", "ggx", None, "float32", None)]


def _before():
    import jax.numpy as jnp

    import phongfit._lookahead as lookahead

    lookahead._past_bound = lambda *args: jnp.array(False)


def _problems(model, metallic, counts, tmp, known_lights=False):
    """Per problem: `(images, fit, render_all)`. `known_lights`: every intensity known (the
    truth's), not only Ia and IL[0]."""
    import dataclasses

    import numpy as np

    import phongfit as pf

    if counts is None:
        subprocess.run([sys.executable, "-m", "phongfit", "synth", "sphere", "--lights", "3",
                        "--size", "256", "--seed", "0", "--out", str(tmp / "sphere")],
                       check=True, capture_output=True)
        dataset = pf.load_dataset(tmp / "sphere")

        def render_all():
            for entry in dataset.images:
                pf.render(dataset.truth, dataset.scene, lights=entry.lights).block_until_ready()

        yield 3, lambda: pf.fit(dataset, model=model, compare=False), render_all
        return
    many = module("many_images", "11_many_images.py")
    if metallic is not None:
        truth = many._truth
        field = "metallic" if model == "ggx" else "m"
        many._truth = lambda *a: dataclasses.replace(truth(*a), **{field: metallic})
    for count in counts:
        scene, images, lights, known, render_all = many.problem(model, count, 1, NOISE)
        if known_lights:
            lit = many._truth(pf, model, count, np.random.default_rng(0))
            known = {**known, "IL": np.asarray(lit.IL).tolist()}
        yield count, (lambda s=scene, i=images, li=lights, k=known: pf.fit(
            s, i, model=model, lights=li, known=k, saturation=None, compare=False)), \
            render_all


def worker(mode: str, case: str, cases=CASES, modes=MODES, before=_before) -> list:
    """The rows of `cases[case]` fitted the way `mode` (`before()` for `modes[1]`)."""
    label, model, metallic, precision, counts, *known_lights = cases[int(case)]
    import jax

    jax.config.update("jax_enable_x64", precision == "float64")
    import numpy as np

    import phongfit as pf

    if mode == modes[1]:
        before()
    spec, rows = pf.get_model(model), []
    with tempfile.TemporaryDirectory() as tmp:
        for count, fit, render_all in _problems(model, metallic, counts, Path(tmp),
                                                 bool(known_lights and known_lights[0])):
            render_all()
            render = median_time(render_all, 3)
            result = fit()  # compiles
            start = time.perf_counter()
            result = fit()
            once = time.perf_counter() - start
            seconds = once if once > 20 else median_time(fit, 3)
            rows.append(dict(count=count, render_s=render, fit_s=seconds, rmse=result.rmse,
                             steps=result.steps,
                             params=np.asarray(spec.to_vector(result.params)).tolist()))
    return rows


def main(cases=CASES, modes=MODES, name="29_bound_stop", title="The bound stop",
         script=__file__) -> None:
    """Each of `cases` both ways (`modes`, each by `script --worker`), as a table in
    results/`name`."""
    lines = [f"# {title} (commit {results_commit()})", "",
             "Experiment 11's problems (128² sphere, one directional light per image, noise "
             f"{NOISE:g}, Ia and IL[0] known), and a noise-free Phong sphere (256², 3 lights) "
             "fitted with GGX. Fit: the median of 3 warm fits in one process per way (one fit "
             "where it took over 20 s), s, and over rendering every image (median of 3). "
             "RMS: the fit's residual, now / before; parameter difference: the largest of any "
             "entry; steps: the solves' on every pixel, now / before.", "",
             f"| problem | precision | images | render (ms) | fit, {modes[0]} | fit, "
             f"{modes[1]} | speed-up | RMS now / before | parameter difference | steps |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for index, (label, _, _, precision, *_) in enumerate(cases):
        runs = {}
        for mode in modes[::-1] if index % 2 else modes:
            done = subprocess.run([sys.executable, script, "--worker", mode, str(index)],
                                  capture_output=True, text=True)
            if done.returncode != 0:
                raise SystemExit(f"{label} {mode}: {done.stderr.strip().splitlines()[-1]}")
            runs[mode] = json.loads(done.stdout)
        for new, old in zip(runs[modes[0]], runs[modes[1]]):
            render, fast, slow = new["render_s"], new["fit_s"], old["fit_s"]
            difference = max(abs(a - b) for a, b in zip(new["params"], old["params"]))
            lines.append(f"| {label} | {precision} | {new['count']} | {1e3 * render:.0f} | "
                         f"{fast:.2f} ({fast / render:.1f}x) | {slow:.2f} "
                         f"({slow / render:.1f}x) | {slow / fast:.1f} | {new['rmse']:.7e} / "
                         f"{old['rmse']:.7e} | {difference:.1e} | {new['steps']} / "
                         f"{old['steps']} |")
    publish(name, lines)


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--worker":
        print(json.dumps(worker(*sys.argv[2:4])))
    else:
        main()
