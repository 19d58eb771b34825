"""What every experiment does with its results: print the table, write it and its figure
under experiments/results/, with where it came from (the commit, machine, JAX and date)."""

import datetime
import json
import os
import platform
from pathlib import Path

RESULTS = Path(__file__).parent / "results"


def pyplot():
    """matplotlib's pyplot, drawing to files (no display)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _processor() -> str:
    """The CPU's model name (from /proc/cpuinfo on Linux), or what `platform` says."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def provenance() -> str:
    """One line: the commit the experiment started on (`STARTED`), the machine, JAX's
    version and the date."""
    import jax

    devices = {d.platform for d in jax.devices()}
    machine = (f"{platform.machine()} {platform.system()}, {_processor()}, "
               f"{os.cpu_count()} cores, "
               + ("CPU only" if devices == {"cpu"} else ", ".join(sorted(devices))))
    return (f"Written by commit {STARTED} on {machine}, JAX {jax.__version__}, "
            f"{datetime.date.today()}.")


def publish(stem: str, lines, figure=None) -> Path:
    """Print the Markdown table `lines` with the `provenance` line, write it to
    `results/STEM.md`, and call `figure(path)` for `results/STEM.png` if given."""
    text = "\n".join([*lines, "", provenance()]) + "\n"
    print(text)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{stem}.md").write_text(text)
    if figure is not None:
        figure(RESULTS / f"{stem}.png")
    return RESULTS / f"{stem}.md"


def module(name: str, file: str):
    """The experiment script `file` (beside this one) imported as `name`: experiments'
    names start with digits, which `import` does not take."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, Path(__file__).parent / file)
    loaded = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(loaded)
    return loaded


def scale_cases(model: str, precision: str, counts, noise: float, per_image: int = 1,
                saturation=None):
    """Experiment 11's problems for a two-way scale comparison, in this process at
    `precision` (call it before JAX computes anything): per image count (`per_image`
    directional lights on in each image), `(row, fit, vector)`: `row` = {"count",
    "render_s"}, the median of 3 renders of every image; `fit()` fits them (`compare`
    off; `saturation` as `fit` takes it, default None: no pixel is left out) and returns
    the FitResult; `vector(result)` its parameters as a list."""
    import functools

    import jax

    jax.config.update("jax_enable_x64", precision == "float64")
    import numpy as np

    import phongfit as pf

    many = module("many_images", "11_many_images.py")
    spec = pf.get_model(model)
    for count in counts:
        scene, images, lights, known, render_all = many.problem(model, count, per_image, noise)
        render_all()
        row = {"count": count, "render_s": median_time(render_all, 3)}
        yield row, functools.partial(pf.fit, scene, images, model=model, lights=lights,
                                     known=known, saturation=saturation, compare=False), \
            lambda result: np.asarray(spec.to_vector(result.params)).tolist()


def median_time(f, repeats: int) -> float:
    """The median wall time of `repeats` calls of `f`, in seconds."""
    import statistics
    import time

    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        f()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def commit() -> str:
    """The short commit of the code that runs, with "+changes" where tracked files other than
    the results differ from it (read this before an experiment runs)."""
    import subprocess

    here = Path(__file__).parent
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                          text=True, cwd=here).stdout.strip() or "unknown"
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".",
                            ":(exclude,top)experiments/results"],
                           capture_output=True, text=True, cwd=here).stdout.strip()
    return head + ("+changes" if dirty else "")


STARTED = commit()  # read when the experiment imports this module, before it runs


def scale_rows(script: str, modes, models=("ggx", "strauss"), extra=()) -> list:
    """Table rows of a two-way scale comparison: per model and precision, `script --scale
    MODEL PRECISION *EXTRA` run in its own process prints a JSON list of rows, each with `count`,
    `render_s` and per mode `(seconds, rmse, parameters)`, or `(seconds, rmse, parameters,
    steps)`, whose steps then get a column; `modes` = (new, before, *more), each further
    mode's time a column of its own at the end. A failed run gives one row with its last line
    of stderr."""
    import json
    import subprocess
    import sys

    rows = []
    for model in models:
        for precision in ("float64", "float32"):
            done = subprocess.run([sys.executable, script, "--scale", model, precision,
                                   *extra],
                                  capture_output=True, text=True)
            if done.returncode != 0:
                rows.append(f"| {model} | {precision} | failed: "
                            f"{done.stderr.strip().splitlines()[-1][:120]} |")
                continue
            for row in json.loads(done.stdout):
                (new, new_rmse, a, *more), (old, old_rmse, b, *was) = row[modes[0]], \
                    row[modes[1]]
                render = row["render_s"]
                gap = (new_rmse - old_rmse) / old_rmse
                difference = max(abs(x - y) for x, y in zip(a, b))
                steps = f" {more[0]} / {was[0]} |" if more else ""
                others = "".join(f" {row[mode][0]:.2f} ({row[mode][0] / render:.1f}x) |"
                                 for mode in modes[2:])
                rows.append(f"| {model} | {precision} | {row['count']} | {1e3 * render:.0f} | "
                            f"{new:.2f} ({new / render:.1f}x) | {old:.2f} ({old / render:.1f}x)"
                            f" | {old / new:.1f} | {gap:+.1e} | {difference:.1e} |{steps}"
                            f"{others}")
    return rows


def ways_in_turn(script: str, modes, cases, rounds: int, alternate: bool = False) -> dict:
    """Two-way comparisons in processes of their own: for each `(model, precision, counts)`
    of `cases`, `script --worker MODE MODEL PRECISION` (a JSON list of rows, one per count,
    each with `render_s`, `fit_s`, `params` and `steps`) runs `rounds` times per way of
    `modes`, the ways' processes in turn (`alternate`: the way run first alternating between
    rounds). `{(model, precision, mode): [each process's rows]}`; a failed process ends the
    run with its last line of stderr."""
    import json
    import subprocess
    import sys

    runs = {}
    for model, precision, _ in cases:
        for turn in range(rounds):
            for mode in modes[::-1] if alternate and turn % 2 else modes:
                done = subprocess.run([sys.executable, script, "--worker", mode, model,
                                       precision], capture_output=True, text=True)
                if done.returncode != 0:
                    raise SystemExit(f"{model} {precision} {mode}: "
                                     f"{done.stderr.strip().splitlines()[-1]}")
                runs.setdefault((model, precision, mode), []).append(json.loads(done.stdout))
    return runs


def way_worker(model: str, precision: str, counts, noise: float) -> list:
    """A `ways_in_turn` worker's rows, in this process as it is patched for its way: per
    image count of `scale_cases`, the render time, a warm fit's (median of 3, after the
    call that compiles), its parameters and its steps."""
    rows = []
    for row, fit, vector in scale_cases(model, precision, counts, noise):
        result = fit()  # compiles
        row.update(fit_s=median_time(fit, 3), params=vector(result), steps=result.steps)
        rows.append(row)
    return rows


def way_rows(runs: dict, modes, cases, digits: int = 1) -> list:
    """Table rows of `ways_in_turn`'s runs, per case and count: the render (ms, the median
    over every process), each way's fit (s, the median over its processes, and over the
    render), the speed-up (to `digits` places), the largest parameter difference between
    the ways' first processes, and steps new / before."""
    import statistics

    lines = []
    for model, precision, counts in cases:
        new, old = (runs[model, precision, mode] for mode in modes)
        for i, count in enumerate(counts):
            render = statistics.median(r[i]["render_s"] for r in new + old)
            fast = statistics.median(r[i]["fit_s"] for r in new)
            slow = statistics.median(r[i]["fit_s"] for r in old)
            difference = max(abs(a - b) for a, b in zip(new[0][i]["params"],
                                                        old[0][i]["params"]))
            lines.append(f"| {model} | {precision} | {count} | {1e3 * render:.0f} | "
                         f"{fast:.2f} ({fast / render:.1f}x) | {slow:.2f} "
                         f"({slow / render:.1f}x) | {slow / fast:.{digits}f} | "
                         f"{difference:.1e} | {new[0][i]['steps']} / {old[0][i]['steps']} |")
    return lines


def problems_each_way(model: str, modes, use, count: int, problem, label) -> dict:
    """`{mode: {seed: (result, seconds)}}`: the problems `problem(seed)` (a scene, its images
    of one light each and the known values) for seeds below `count`, fitted by `model` each
    way of `modes` (`use(mode)` sets one up), `saturation=None`, `compare` off; `seconds`
    that of a warm fit, after one that compiles where the shapes are new. Each fit prints a
    line ending with `label(seed, result)`."""
    import time

    import phongfit as pf

    out = {}
    for mode in modes:
        use(mode)
        out[mode] = {}
        for seed in range(count):
            scene, images, known = problem(seed)
            options = dict(model=model, known=known, saturation=None, compare=False,
                           lights=[[k] for k in range(len(images))])
            pf.fit(scene, images, **options)  # compiles (where the shapes are new)
            begin = time.perf_counter()
            result = pf.fit(scene, images, **options)
            seconds = time.perf_counter() - begin
            out[mode][seed] = (result, seconds)
            print(f"{model} {mode} {seed}: {label(seed, result)}, {seconds:.2f} s",
                  flush=True)
    return out


def noisy_same_optimum(count: int, modes, use, noise: float, same: float, winner: str):
    """`(rows, differ)`: experiment 22's problems (experiment 20's, 16 images of one light
    each, Gaussian `noise` added from seed 20000 + the problem's) fitted the ways of `modes`
    (`use(mode)` sets one up; the first is the new way), float64: per model (GGX, Strauss) a
    table row per way (median, min, max and total warm fit time, one each after a fit that
    compiles it) and one of how many reach the same optimum (RMS residuals within `same`,
    relative; else which is lower, `winner` naming the new way); `differ`: a row for each
    problem whose optima differ."""
    import statistics

    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np

    import phongfit as pf

    many = module("many", "20_start_subsample.py")

    rows, differ = [], []
    for model in ("ggx", "strauss"):
        def noisy(seed, model=model):
            scene, images, known, _ = many.problem(model, seed)
            rng = np.random.default_rng(20_000 + seed)
            return scene, [image + noise * rng.standard_normal(image.shape)
                           for image in images], known

        fits = problems_each_way(model, modes, use, count, noisy,
                                 lambda _, result: f"rmse/noise {result.rmse / noise:.6f}")
        out = {mode: {seed: (result.rmse, seconds,
                             np.asarray(pf.get_model(model).to_vector(result.params)))
                      for seed, (result, seconds) in fits[mode].items()}
               for mode in modes}
        alike = lower = higher = 0
        for seed in range(count):
            a, b = out[modes[0]][seed], out[modes[1]][seed]
            gap = (a[0] - b[0]) / b[0]
            if abs(gap) <= same:
                alike += 1
                continue
            lower, higher = lower + (gap < 0), higher + (gap > 0)
            differ.append(f"| {model} | {seed} | {a[0] / noise:.6f} | {b[0] / noise:.6f} | "
                          f"{gap:+.2e} | {float(np.max(np.abs(a[2] - b[2]))):.2e} |")
        for mode in modes:
            times = [out[mode][s][1] for s in range(count)]
            rows.append(f"| {model} | {mode} | {statistics.median(times):.2f} | "
                        f"{min(times):.2f} | {max(times):.2f} | {sum(times):.1f} |")
        largest = max(float(np.max(np.abs(out[modes[0]][s][2] - out[modes[1]][s][2])))
                      for s in range(count))
        rows.append(f"| {model} | same optimum in {alike} of {count}; {winner} lower in "
                    f"{lower}, higher in {higher}; largest parameter difference "
                    f"{largest:.1e} | | | | |")
    return rows, differ


def convergence_lines(count: int, rows, differ, way: str, names, noise: float,
                      same: float) -> list:
    """The convergence section of a results file, for `noisy_same_optimum`'s `rows` and
    `differ` on `count` problems per model: its table (`way` the column naming each row's
    way), then the problems whose optima differ (`names`: the new and the old way's
    columns) or a line that none do."""
    lines = [f"## Convergence: {count} random problems per model, with noise", "",
             "Experiment 22's problems (experiment 20's 64² shapes, 16 images of one "
             f"directional light each, Ia and IL[0] known), Gaussian noise {noise:g}, "
             f"float64. The same optimum: RMS residuals within {same:g} of each other "
             "(relative). Warm fit times (one each, after a fit that compiled it).", "",
             f"| model | {way} | median s | min s | max s | total s |",
             "|---|---|---|---|---|---|", *rows, ""]
    if differ:
        return lines + ["Problems whose optima differ (RMS residual over the noise):", "",
                        f"| model | seed | {names[0]} | {names[1]} | relative gap | largest "
                        "parameter difference |", "|---|---|---|---|---|---|", *differ, ""]
    return lines + ["Every problem reached the same optimum both ways.", ""]


def worker_pairs(script: str, cases, problems, ways, key: str = "mode"):
    """Per `(model, precision)` of `cases`, the rows that `script --size-worker MODEL
    PRECISION` prints (a JSON list, in a process of its own), paired: per `(count,
    per_image)` of `problems`, `(model, precision, count, per_image, first, second)`, the
    rows of `ways`' first and second way (each row names its way under `key`)."""
    import json
    import subprocess
    import sys

    for model, precision in cases:
        done = subprocess.run([sys.executable, script, "--size-worker", model, precision],
                              capture_output=True, text=True, check=True)
        rows = json.loads(done.stdout.splitlines()[-1])
        for count, per_image in problems:
            first, second = (next(r for r in rows if (r["count"], r["per_image"], r[key])
                                  == (count, per_image, way)) for way in ways[:2])
            yield model, precision, count, per_image, first, second


def solve_size(fit):
    """`(result, sizes, data, start_data)`: `fit()`'s result, and `jit(_solve)` compiled for
    the solve that fit made (its own arguments, taken from its call), in this process as it
    is set up: `sizes` = {"fusions": fused kernels in the optimised HLO, "instructions": its
    instructions, "bytes": the serialised executable, what a later process reads from the
    compilation cache, "compile_s": XLA's compile of it, "load_s": the median of 3 loads of
    the serialised executable (XLA deserialising it, as a warm process does)}."""
    import time

    import jax
    from jax.experimental import serialize_executable

    from phongfit.fitting import _fit, _stored

    solves, call = [], _stored.call

    def grab(fn, args, template):
        if fn is _fit._solve:
            solves.append(args)
        return call(fn, args, template)

    _stored.call = grab
    try:
        result = fit()
    finally:
        _stored.call = call
    spec, data, start_data, *rest = solves[0]
    lowered = jax.jit(lambda d, s: _fit._solve.__wrapped__(spec, d, s, *rest)).lower(
        data, start_data)
    begin = time.perf_counter()
    compiled = lowered.compile()
    compile_s = time.perf_counter() - begin
    text = compiled.as_text()
    payload = serialize_executable.serialize(compiled)
    return result, {"fusions": text.count(" fusion("),
                    "instructions": sum(" = " in line for line in text.splitlines()),
                    "bytes": len(payload[0]), "compile_s": compile_s,
                    "load_s": median_time(
                        lambda: serialize_executable.deserialize_and_load(*payload), 3)}, \
        data, start_data


def two_way_scale(model: str, precision: str, counts, noise: float, modes, use,
                  per_image: int = 1, saturation=None) -> list:
    """A `scale_rows` worker's rows: per image count of `scale_cases`, the render time, and
    per way of `modes` (`use(mode)` sets one up) the median of 3 warm fits (after the call
    that compiles), its RMS and its parameters; each row also printed to stderr as it is
    done."""
    import json
    import sys

    rows = []
    for row, fit, vector in scale_cases(model, precision, counts, noise, per_image,
                                        saturation):
        for mode in modes:
            use(mode)
            result = fit()
            row[mode] = (median_time(fit, 3), result.rmse, vector(result))
        print(json.dumps(row), file=sys.stderr, flush=True)
        rows.append(row)
    return rows


def _timed(command, env) -> float:
    import subprocess
    import time

    begin = time.perf_counter()
    subprocess.run(command, check=True, env=env, capture_output=True)
    return time.perf_counter() - begin


def cli_in_turns(script: str, models, rounds: int, separate: bool = False, inspect=None):
    """`(times, found)`: warm `phongfit fit` on experiment 05's dataset (256², 3 lights,
    float64, progress on) from process start to exit, each model both ways ("now" and
    "before": `script --cli WAY ARGV...` runs the CLI that way), beside `import jax,
    optimistix, phongfit` (key "import"); `rounds` rounds in turns after two runs of each
    (the first compiles, stores and records). With `separate`, each way has a cache folder
    of its own (where the ways store different files under the same keys). `found[way]`:
    the bytes of its folder's stored solves ("exports") and of all of it ("all"), each
    model's fitted parameters ("params", from its last run) and, with `inspect`, what
    `inspect(folder)` returns ("inspect"), called once the runs are done."""
    import subprocess
    import sys
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        folders = {way: Path(tmp) / (f"cache-{way}" if separate else "cache")
                   for way in ("now", "before")}
        dataset = Path(tmp) / "sphere"
        subprocess.run([sys.executable, "-m", "phongfit", "synth", "sphere", "--lights", "3",
                        "--size", "256", "--seed", "0", "--out", str(dataset)], check=True,
                       env={**os.environ, "PHONGFIT_CACHE": str(folders["now"])},
                       capture_output=True)
        runs = {"import": ([sys.executable, "-c", "import jax, optimistix, phongfit"],
                           folders["now"])}
        for model in models:
            for way in ("now", "before"):
                argv = ["fit", str(dataset), "--model", model, "--out",
                        str(Path(tmp) / f"{model}-{way}.json")]
                runs[(model, way)] = ([sys.executable, script, "--cli", way, *argv],
                                      folders[way])
                for _ in range(2):
                    _timed(runs[(model, way)][0], _cache_env(folders[way]))
        times = {key: [] for key in runs}
        for _ in range(rounds):
            for key, (command, folder) in runs.items():
                times[key].append(_timed(command, _cache_env(folder)))
                print(key, f"{times[key][-1]:.2f}", file=sys.stderr, flush=True)
        found = {}
        for way, folder in folders.items():
            found[way] = {**_folder_sizes(folder), "params": {
                model: json.loads((Path(tmp) / f"{model}-{way}.json").read_text())["params"]
                for model in models}}
            if inspect is not None:
                found[way]["inspect"] = inspect(folder)
    return times, found


def _cache_env(folder: Path) -> dict:
    return {**os.environ, "PHONGFIT_CACHE": str(folder)}


def _folder_sizes(folder: Path) -> dict:
    """Bytes of the stored solves (`.jaxexport`) and of the whole folder."""
    files = [p for p in folder.rglob("*") if p.is_file()]
    return {"exports": sum(p.stat().st_size for p in files if p.suffix == ".jaxexport"),
            "all": sum(p.stat().st_size for p in files)}


def cli_turn_lines(times: dict, models, ways, faster: str) -> list:
    """The table of `cli_in_turns`'s times: per model the medians (min-max) of each way and
    over the import's median, the median of each round's difference (now - before), and in
    how many rounds `faster` (the way now) was the faster."""
    import statistics

    median = {key: statistics.median(values) for key, values in times.items()}
    imports, rounds = median["import"], len(times["import"])
    lines = [f"Medians of {rounds} rounds taken in turns (min-max beside), and each over the "
             f"import's median ({imports:.2f} s, {min(times['import']):.2f}-"
             f"{max(times['import']):.2f}).", "",
             f"| model | {ways[0]} (s) | over the import | {ways[1]} (s) | over the import | "
             f"difference in each round, median (s) | rounds {faster} was faster |",
             "|---|---|---|---|---|---|---|"]
    for model in models:
        cells = []
        for way in ("now", "before"):
            each = times[(model, way)]
            cells.append(f"{median[(model, way)]:.2f} ({min(each):.2f}-{max(each):.2f}) | "
                         f"+{median[(model, way)] - imports:.2f}")
        gaps = [a - b for a, b in zip(times[(model, "now")], times[(model, "before")])]
        cells.append(f"{statistics.median(gaps):+.2f} | {sum(g < 0 for g in gaps)} of {rounds}")
        lines.append(f"| {model} | {' | '.join(cells)} |")
    return lines
