"""The `phongfit` command line: fit, render, check (and commands that other packages add
through the `phongfit.commands` entry point group, such as data_synth's `synth` and `demo`)."""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sys
import threading
from importlib.metadata import entry_points
from pathlib import Path

from ._progress import Heartbeat, Progress
from .models import MODELS, get_model

EXIT_OK, EXIT_NOT_DETERMINED, EXIT_BAD_INPUT = 0, 1, 2


def _setup_jax(float32: bool) -> None:
    import jax

    jax.config.update("jax_enable_x64", not float32)
    cache = os.environ.get("PHONGFIT_CACHE", str(Path.home() / ".cache" / "phongfit" / "jax"))
    if cache:
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)


def _parse_known(pairs: list[str]) -> dict:
    from ._errors import InputError

    known: dict = {}
    for pair in pairs or []:
        key, sep, value = pair.partition("=")
        if not sep:
            raise InputError(f"expected KEY=VALUE, got {pair!r}", field="--known")
        try:
            parsed = json.loads(value)
        except json.JSONDecodeError:
            raise InputError(f"the value of {key} is not JSON: {value!r}",
                             field="--known") from None
        if key.startswith("IL[") and key.endswith("]"):
            index = key[3:-1].strip()
            if not index.isdigit():
                raise InputError(f"expected a light number in {key!r}, e.g. IL[0]=0.5",
                                 field="--known")
            known.setdefault("IL", {})[int(index)] = parsed
        else:
            known[key] = parsed
    return known


class _Interrupts:
    """SIGINT and SIGTERM end the run at once with exit code 130, except while an output file
    is being written: then the write completes (it renames a finished temporary file into
    place) and the run ends after it. So no partial result can exist, and nothing is raised
    into whatever Python happens to be running (a JAX callback, a finaliser), which would
    print a traceback."""

    writing = False
    pending = False

    @classmethod
    def handle(cls, signum, frame):
        if cls.writing:
            cls.pending = True
            return
        cls.stop()

    @staticmethod
    def stop():
        sys.stdout.flush()
        print("phongfit: interrupted; no result was written", file=sys.stderr, flush=True)
        os._exit(130)

    @classmethod
    @contextlib.contextmanager
    def writing_outputs(cls):
        cls.writing = True
        try:
            yield
        finally:
            cls.writing = False
            if cls.pending:
                print("phongfit: interrupted after writing its output", file=sys.stderr,
                      flush=True)
                os._exit(130)


def _summary(result, truth=None) -> str:
    import numpy as np

    rows = result.table()
    same_kind = truth is not None and type(truth) is type(result.params)
    true = np.asarray(get_model(result.model).to_vector(truth)) if same_kind else None
    lines = [f"{'parameter':<10} {'estimate':>12} {'± stderr':>12}"
             + (f" {'truth':>12}" if true is not None else "")]
    for i, (name, value, err) in enumerate(rows):
        err_text = ("-" if np.isnan(err) else "undetermined" if not np.isfinite(err)
                    else f"{err:.3g}")
        line = f"{name:<10} {value:>12.6g} {err_text:>12}"
        if true is not None:
            line += f" {float(true[i]):>12.6g}"
        lines.append(line)
    status = "converged" if result.converged else "NOT converged"
    lines.append(f"model {result.model}: rmse {result.rmse:.4g}, {result.steps} steps, "
                 f"{status}")
    identifiability = getattr(result, "identifiability", None)
    if identifiability is not None:
        lines += [f"gauge: {g}" for g in identifiability.gauges]
    lines += [f"warning: {w}" for w in getattr(result, "warnings", ())]
    lines += [f"undetermined: {n}" for n in getattr(result, "undetermined", ())]
    return "\n".join(lines)


def run_fit(args) -> int:
    from ._errors import InputError

    paths = _dataset_paths(args.dataset)
    if len(paths) == 1 and args.out_dir is None:
        return _fit_one(args, paths[0], Path(args.out or "result.json"))
    if args.out is not None:
        raise InputError("with several datasets, give --out-dir (one result per dataset), "
                         "not --out", field="--out")
    if args.plot:
        raise InputError("--plot draws one fit; leave it out with several datasets",
                         field="--plot")
    return _fit_many(args, paths, Path(args.out_dir or "results"))


def _dataset_paths(patterns: list[str]) -> list[str]:
    """The dataset folders: each argument as it is, or, holding a wildcard the shell left
    (quoted), what it matches."""
    import glob

    from ._errors import InputError

    paths = []
    for pattern in patterns:
        if glob.has_magic(pattern):
            matched = sorted(glob.glob(pattern))
            if not matched:
                raise InputError(f"no dataset folder matches {pattern!r}", field="DATASET")
            paths += matched
        else:
            paths.append(pattern)
    return paths


def _fit_many(args, paths: list[str], out_dir: Path) -> int:
    """Each dataset in turn, in this process (same shapes reuse the compiled fit); a bad one
    is reported in the summary and the rest go on."""
    from ._errors import InputError

    names = [Path(p).resolve().name for p in paths]
    if len(set(names)) != len(names):
        raise InputError("two datasets have the same folder name; their results would share "
                         "a file in --out-dir", field="DATASET")
    quiet = argparse.Namespace(**{**vars(args), "quiet": True})
    rows = []
    for i, (path, name) in enumerate(zip(paths, names), 1):
        if not args.quiet:
            print(f"[{i}/{len(paths)}] fitting {path}", file=sys.stderr, flush=True)
        try:
            code = _fit_one(quiet, path, out_dir / f"{name}.json")
            doc = json.loads((out_dir / f"{name}.json").read_text())
            rows.append((path, code, f"{doc['params']['model']}, rmse {doc['rmse']:.4g}, "
                                     f"{doc['steps']} steps" + ("" if doc["converged"]
                                                                else ", NOT converged")))
        except InputError as error:
            rows.append((path, EXIT_BAD_INPUT, f"error: {error}"))
    print(f"{'dataset':<32} {'exit':>4}  result")
    for path, code, text in rows:
        print(f"{path:<32} {code:>4}  {text}")
    failed = sum(code == EXIT_BAD_INPUT for _, code, _ in rows)
    print(f"{len(rows) - failed} of {len(rows)} fitted; results in {out_dir}"
          + (f"; {failed} with bad input (exit 2)" if failed else ""))
    return max(code for _, code, _ in rows)


def _fit_one(args, path: str, out: Path) -> int:
    import numpy as np

    import phongfit

    from ._imageio import atomic_write_text, write_image

    dataset = phongfit.load_dataset(path)
    if not args.quiet:
        print(f"fitting {path}: {len(dataset.images)} image(s), "
              f"{dataset.scene.num_lights} light(s)", file=sys.stderr, flush=True)
    progress = Progress(args.quiet)
    # A host callback keeps JAX from caching the compiled fit on disk, so the loss history is
    # recorded only for the --plot loss curve; otherwise a heartbeat thread shows progress.
    watch = bool(args.plot)
    options = dict(known=_parse_known(args.known), solver=args.solver, gauge=not args.no_gauge)
    if args.holdout is not None:
        options["holdout"] = args.holdout
    if args.devices is not None:
        options["devices"] = args.devices
    choice = None
    if args.texture and (args.model == "auto" or get_model(args.model).linear_diffuse is None):
        textured = [m for m in MODELS if get_model(m).linear_diffuse is not None]
        raise phongfit.InputError(f"--texture needs a model whose diffuse term is linear in one "
                                  f"colour ({', '.join(textured)}), not --model {args.model}",
                                  field="--model")
    if args.model == "auto":
        choice = phongfit.select_model(dataset, **options)
        result = choice.best
    else:
        with Heartbeat(args.quiet or watch):
            result = phongfit.fit(dataset, model=args.model, texture=args.texture,
                                  callback=progress if watch else None, **options)
    doc = {"phongfit_version": phongfit.__version__, "dataset": str(path),
           **result.to_dict(), "loss_history": progress.losses}
    if choice is not None:
        doc["model_selection"] = choice.to_dict()
        if not args.quiet:
            print(f"model choice by {choice.criterion}: "
                  + ", ".join(f"{s['model']} {s['score']:.6g}" for s in choice.scores)
                  + f" -> {result.model}")
    with _Interrupts.writing_outputs():
        if args.texture:
            albedo = out.with_name(out.stem + "_albedo.exr")
            write_image(albedo, result.albedo)
            write_image(albedo.with_name(out.stem + "_albedo_stderr.exr"),
                        np.where(np.isfinite(result.albedo_stderr), result.albedo_stderr, -1))
            doc["texture"] = {"albedo": albedo.name, "albedo_stderr": albedo.stem + "_stderr.exr",
                              "note": "linear EXR; stderr -1 where the albedo is not determined "
                                      "(outside the mask, unlit, or a global parameter it "
                                      "depends on is undetermined)"}
        atomic_write_text(out, json.dumps(doc, indent=2) + "\n")
    if not args.quiet:
        print(_summary(result, dataset.truth))
        if result.holdout is not None:
            h = result.holdout
            print(f"held out {len(h['images'])} image(s): rmse {h['rmse']:.4g}, relative "
                  f"rmse {h['relative_rmse']:.4g}")
        print(f"result written to {out}")
    if args.plot:
        from ._plot import fit_figure

        with _Interrupts.writing_outputs():
            fit_figure(dataset, result, progress.losses, args.plot)
    return EXIT_OK if result.ok else EXIT_NOT_DETERMINED


def _read_params(path: Path, kind: str, extra: tuple[str, ...] = ()):
    """`(params, model name)` from a parameter JSON or a result JSON (its `params`); the
    top-level keys `extra` are not parameters (they are left to the caller)."""
    from ._errors import InputError
    from .models import params_from_dict

    if not path.is_file():
        raise InputError(f"the {kind} file does not exist", file=str(path))
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise InputError(f"not valid JSON ({error})", file=str(path)) from None
    values = doc.get("params", doc) if isinstance(doc, dict) else doc
    if isinstance(values, dict):
        values = {k: v for k, v in values.items() if k not in extra}
    params = params_from_dict(values, source=str(path))
    return params, get_model(values.get("model", "phong")).name


def run_render(args) -> int:
    import phongfit

    from ._evaluate import light_intensities
    from ._imageio import write_image

    dataset = phongfit.load_dataset(args.dataset)
    params, model = _read_params(Path(args.params), "parameter")
    model = args.model or model
    # The material from the file; each light's intensity from the dataset's own known values
    # (times a result's fitted IL_scale where they are relative), else from the file.
    doc = json.loads(Path(args.params).read_text())
    doc = doc if isinstance(doc, dict) else {}
    params, _ = light_intensities(dataset, params, model=model, IL_scale=doc.get("IL_scale"),
                                  stderr=doc.get("stderr"))
    out = Path(args.out)
    for entry in dataset.images:
        name = Path(entry.file)
        if args.format:
            name = name.with_suffix("." + args.format)
        image = dataset.scene.crop(phongfit.render(params, dataset.scene, lights=entry.lights,
                                                   model=model), entry.view)
        encoding = args.encoding or entry.encoding
        integer = name.suffix.lower() == ".png"
        bits = _source_bits(dataset.path / entry.file) if not args.format else None
        with _Interrupts.writing_outputs():
            write_image(out / name, image, encoding=encoding,
                        bits=bits or (16 if integer else None))
        if not args.quiet:
            print(f"wrote {out / name}")
    return EXIT_OK


def _source_bits(path: Path):
    from ._imageio import read_raw

    _, full_range = read_raw(path)
    return {255: 8, 65535: 16}.get(full_range)


def run_check(args) -> int:
    import numpy as np

    import phongfit

    dataset = phongfit.load_dataset(args.dataset)
    scene = dataset.scene
    checked = phongfit.check(dataset, model=args.model, known=_parse_known(args.known))
    counts = checked.pixels
    print(f"dataset {dataset.path}: {len(dataset.images)} image(s), {scene.num_lights} "
          f"light(s), {int(np.asarray(scene.gbuffer.mask).sum())} masked pixels "
          f"({counts['saturated']} saturated, {counts['nonfinite']} non-finite)")
    print(f"model {checked.model}: to fit: {len(checked.fitted)} values; known: "
          f"{list(checked.known) or 'nothing'}")
    report = checked.identifiability
    for gauge in report.gauges:
        print(f"gauge needed: {gauge}")
    for message in report.messages:
        print(f"not determined: {message}")
    if report.determined and not report.gauges:
        print("every parameter is determined by the data")
    return EXIT_OK if report.determined else EXIT_NOT_DETERMINED


def run_export(args) -> int:

    from ._export import export_material
    from ._imageio import atomic_write_text

    path = Path(args.result)
    params, model = _read_params(path, "result")
    material = export_material(params, model, args.to, name=path.stem)
    if args.to == "gltf":  # a minimal glTF 2.0 document holding the one material
        text = json.dumps({"asset": {"version": "2.0", "generator": "phongfit"},
                           "materials": [material]}, indent=2) + "\n"
    else:
        text = material
    out = Path(args.out or path.with_suffix(".gltf" if args.to == "gltf" else ".xml"))
    with _Interrupts.writing_outputs():
        atomic_write_text(out, text)
    if not args.quiet:
        print(f"wrote {out}")
    return EXIT_OK


def _image_list(text: str | None):
    from ._errors import InputError

    if text is None:
        return None
    try:
        return [int(x) for x in text.split(",")]
    except ValueError:
        raise InputError(f"expected image numbers separated by commas (0-based, in "
                         f"filenames.txt order), e.g. 0,2,4; got {text!r}",
                         field="--images") from None


def run_import_diligent(args) -> int:
    from .importers import import_diligent

    # The dataset is written beside OUT and renamed into place: an interrupt leaves none.
    path = import_diligent(args.source, args.out, images=_image_list(args.images),
                           every=args.every, offset=args.offset, overwrite=args.overwrite)
    if not args.quiet:
        print(f"wrote {path}")
    return EXIT_OK


def run_import_mesh(args) -> int:
    from .importers import import_mesh

    path = import_mesh(args.mesh, args.cameras, args.lights, args.out,
                       image_dir=args.image_dir, normals=args.normals,
                       shadows=not args.no_shadows, encoding=args.encoding,
                       overwrite=args.overwrite)
    if not args.quiet:
        print(f"wrote {path}")
    return EXIT_OK


def _register_import(commands) -> None:
    importer = commands.add_parser("import", help="convert a capture in another layout into "
                                                  "a dataset")
    layouts = importer.add_subparsers(dest="layout", metavar="LAYOUT", required=True)
    diligent = layouts.add_parser(
        "diligent", help="a DiLiGenT photometric-stereo object folder (filenames.txt, "
                         "light_directions.txt, light_intensities.txt, mask.png, "
                         "Normal_gt.mat, 16-bit PNGs)")
    diligent.add_argument("source", help="the object folder")
    diligent.add_argument("--out", required=True, help="dataset folder to write")
    diligent.add_argument("--images", metavar="I,J,...",
                          help="import only these images (0-based, in filenames.txt order)")
    diligent.add_argument("--every", type=int, metavar="K",
                          help="import every K-th image (with --offset: a train/test split)")
    diligent.add_argument("--offset", type=int, default=0,
                          help="the first image --every takes (default 0)")
    diligent.add_argument("--overwrite", action="store_true", help="replace OUT if it exists")
    diligent.add_argument("--quiet", action="store_true")
    diligent.set_defaults(run=run_import_diligent)
    mesh = layouts.add_parser(
        "mesh", help="a triangle mesh (OBJ, PLY, glTF/GLB) seen by calibrated pinhole cameras, "
                     "with calibrated lights: one G-buffer per camera, shadows by ray casting "
                     "(needs pip install 'phongfit[mesh]')")
    mesh.add_argument("mesh", help="the mesh file, in world units")
    mesh.add_argument("--cameras", required=True,
                      help='a JSON file {"images": [{"file", "K", "R", "t", "lights"}]} '
                           "(OpenCV intrinsics, world-to-camera R and t, the lights on), or "
                           "a COLMAP folder with cameras.txt and images.txt")
    mesh.add_argument("--lights", required=True,
                      help='a JSON file {"lights": [...], "known": {...}} in the dataset '
                           'format\'s terms (with COLMAP cameras, "images": {NAME: [lights]} '
                           "too)")
    mesh.add_argument("--out", required=True, help="dataset folder to write")
    mesh.add_argument("--image-dir", help="folder of the image files (default: the cameras "
                                          "file's folder, or the COLMAP folder)")
    mesh.add_argument("--normals", choices=("smooth", "face"), default="smooth",
                      help="smooth: the mesh's vertex normals interpolated across each "
                           "triangle (default); face: each triangle's own")
    mesh.add_argument("--no-shadows", action="store_true",
                      help="leave out shadow rays (no visibility: every light reaches every "
                           "point)")
    mesh.add_argument("--encoding", choices=("srgb", "linear"),
                      help="the images' encoding (default: their format's: sRGB for integer "
                           "files, linear for float)")
    mesh.add_argument("--overwrite", action="store_true", help="replace OUT if it exists")
    mesh.add_argument("--quiet", action="store_true")
    mesh.set_defaults(run=run_import_mesh)


def run_evaluate(args) -> int:
    import phongfit

    from ._imageio import atomic_write_text, write_image

    dataset = phongfit.load_dataset(args.dataset)
    path = Path(args.params)
    params, model = _read_params(path, "result")
    doc = json.loads(path.read_text())
    doc = doc if isinstance(doc, dict) else {}
    measured = phongfit.evaluate(dataset, params, model=model, IL_scale=doc.get("IL_scale"),
                                 stderr=doc.get("stderr"))
    print(f"{'image':<24} {'values':>8} {'rmse':>11} {'rel. rmse':>11} {'psnr':>8}")
    number = lambda v, spec: "-" if v is None else format(v, spec)  # noqa: E731
    for row in [*measured.images, {"file": "overall", **measured.overall}]:
        print(f"{row['file']:<24} {row['values']:>8} {number(row['rmse'], '.4g'):>11} "
              f"{number(row['relative_rmse'], '.4g'):>11} {number(row['psnr'], '.2f'):>8}")
    if args.out:
        out = Path(args.out)
        folder = Path(args.residuals or out.with_name(out.stem + "_residuals"))
        with _Interrupts.writing_outputs():
            for row, residual in zip(measured.images, measured.residuals):
                write_image(folder / (Path(row["file"]).stem + ".exr"), residual)
            atomic_write_text(out, json.dumps(
                {"phongfit_version": phongfit.__version__, "dataset": str(args.dataset),
                 "params": str(path), **measured.to_dict(),
                 "residuals": {"folder": str(folder), "note": "linear EXR, predicted - "
                               "observed; NaN where a value is not used (outside the mask, "
                               "saturated, non-finite)"}}, indent=2) + "\n")
        if not args.quiet:
            print(f"metrics written to {out}, residual images to {folder}")
    return EXIT_OK


def _candidates(text: str, scene):
    import numpy as np

    from ._errors import InputError
    from ._plan import hemisphere, ring, view_axis

    kind, _, rest = text.partition(":")
    parts = rest.split(":") if rest else []
    try:
        if kind == "hemisphere" and len(parts) == 1:
            return hemisphere(int(parts[0]), axis=view_axis(scene))
        if kind == "ring" and len(parts) == 2:
            return ring(int(parts[0]), float(parts[1]), axis=view_axis(scene))
        if kind == "points" and len(parts) == 2:
            mask = np.asarray(scene.gbuffer.mask)
            centre = np.asarray(scene.gbuffer.position)[mask].mean(axis=0)
            return hemisphere(int(parts[0]), axis=view_axis(scene),
                              distance=float(parts[1]), centre=centre)
    except ValueError:
        pass
    raise InputError(f"expected hemisphere:N, ring:N:ELEVATION or points:N:DISTANCE, got "
                     f"{text!r}", field="--candidates")


def _read_prior(path: Path):
    """`(prior, model name)`: a parameter or result JSON (one material), or one with
    `"ranges"` (and `"samples"`, default 8, `"seed"`): `prior_samples` across them."""
    import phongfit

    from ._errors import InputError

    base, model = _read_params(path, "prior", extra=("ranges", "samples", "seed"))
    doc = json.loads(path.read_text())
    if not isinstance(doc, dict) or "ranges" not in doc:
        return base, model
    try:
        return phongfit.prior_samples(base, doc["ranges"], doc.get("samples", 8),
                                      seed=doc.get("seed", 0)), model
    except InputError as error:
        raise InputError(error.message, file=str(path),
                         field=(error.field or "").removeprefix("prior.")) from None


def run_plan(args) -> int:
    import shutil

    import phongfit

    from ._imageio import atomic_write_text
    from ._plot import plan_figure

    dataset = phongfit.load_dataset(args.dataset)
    candidates = _candidates(args.candidates, dataset.scene)
    prior, model = _read_prior(Path(args.prior))
    target = None if args.target is None else [t.strip() for t in args.target.split(",")]
    planned = phongfit.plan(dataset.scene, candidates, prior=prior, model=args.model or model,
                            images=args.images, target=target, criterion=args.criterion,
                            noise=args.noise)
    out = Path(args.out)
    for i, (c, row) in enumerate(zip(planned.chosen, planned.to_dict()["after_each_image"])):
        shown = ", ".join(f"{n} {row['stderr'][n]:.3g}" if row["stderr"][n] is not None
                          else f"{n} undetermined" for n in planned.target)
        print(f"image {i + 1}: candidate {c}: predicted stderr {shown}")
    from ._dataset import scene_json

    camera, lights = scene_json(phongfit.Scene(dataset.scene.camera,
                                               [li for group in planned.lights for li in group],
                                               dataset.scene.gbuffer))
    images, at = [], 0
    for i, group in enumerate(planned.lights):
        images.append({"file": f"image_{i:03d}.png", "lights": list(range(at, at + len(group)))})
        at += len(group)
    # Capture each image with its lights on and save it under its file name: then the
    # folder is a dataset.
    capture = {"format": 1, "camera": camera, "lights": lights, "gbuffer": "gbuffer.npz",
               "images": images}
    with _Interrupts.writing_outputs():
        out.mkdir(parents=True, exist_ok=True)
        gbuffer = dataset.path / json.loads((dataset.path / "scene.json").read_text()).get(
            "gbuffer", "gbuffer.npz")
        shutil.copyfile(gbuffer, out / "gbuffer.npz")
        atomic_write_text(out / "scene.json", json.dumps(capture, indent=2) + "\n")
        atomic_write_text(out / "plan.json", json.dumps(
            {"phongfit_version": phongfit.__version__, "model": args.model or model,
             "noise": args.noise, "candidates": args.candidates, **planned.to_dict()},
            indent=2) + "\n")
        plan_figure(planned, candidates, out / "plan.png")
    if not args.quiet:
        print(f"plan written to {out}")
    return EXIT_OK


def _interruptible(run, args) -> int:
    """`run(args)` on a worker thread while the main thread waits in short slices, so that
    SIGINT and SIGTERM are handled within a fraction of a second even while the worker
    waits inside XLA (Python runs signal handlers on the main thread only, and not while it
    is blocked in native code)."""
    outcome: dict = {}

    def target():
        try:
            outcome["value"] = run(args)
        except BaseException as error:  # re-raised on the main thread
            outcome["error"] = error

    worker = threading.Thread(target=target, name="phongfit-run", daemon=True)
    worker.start()
    while worker.is_alive():
        worker.join(0.1)
    if "error" in outcome:
        raise outcome["error"]
    return outcome["value"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="phongfit", description=" ".join(__doc__.split()))
    parser.add_argument("--float32", action="store_true",
                        help="compute in float32 (default: float64)")
    parser.add_argument("--version", action="store_true", help="print the version")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")
    fit = commands.add_parser("fit", help="fit a dataset and write the result JSON")
    fit.add_argument("dataset", nargs="+", metavar="DATASET",
                     help="a dataset folder; several (or a quoted wildcard) are fitted one "
                          "after another, one result each in --out-dir")
    fit.add_argument("--out", help="result file (default: result.json; the dataset is never "
                                   "written to)")
    fit.add_argument("--out-dir", metavar="DIR",
                     help="with several datasets: the folder for their results, DIR/NAME.json "
                          "(default: results)")
    fit.add_argument("--known", action="append", metavar="KEY=VALUE",
                     help="a known value, e.g. Ia=0.3 or IL=[[0.7,0.7,0.7],null] or IL[1]=0.5")
    fit.add_argument("--model", default="phong",
                     choices=[*MODELS, "auto"],
                     help="reflectance model (default: phong, the dataset format's); auto fits "
                          "each and keeps the best by held-out error (or BIC)")
    fit.add_argument("--texture", action="store_true",
                     help="fit a per-pixel diffuse colour with a Phong-family model (needs "
                          "2+ images with different lights); writes RESULT_albedo.exr beside "
                          "the result")
    fit.add_argument("--solver", default="lm", choices=["lm", "gauss-newton", "dogleg",
                                                        "bfgs"])
    fit.add_argument("--no-gauge", action="store_true",
                     help="report undetermined directions instead of applying gauges")
    fit.add_argument("--plot", metavar="FIG.png",
                     help="figure: observed | fitted | residual, and loss per step")
    fit.add_argument("--holdout", type=int, metavar="K",
                     help="leave every K-th image out of the fit and report the error "
                          "predicting them (in the result's holdout)")
    fit.add_argument("--devices", type=int, metavar="N",
                     help="split the pixels over N devices (default: every visible one; the "
                          "result records how many)")
    fit.add_argument("--quiet", action="store_true")
    fit.set_defaults(run=run_fit)
    render = commands.add_parser("render", help="render a dataset's images with parameters")
    render.add_argument("dataset")
    render.add_argument("--params", required=True, help="parameter JSON (or a result JSON)")
    render.add_argument("--out", required=True, help="output folder")
    render.add_argument("--model", choices=list(MODELS),
                        help="reflectance model (default: the parameter file's, else phong)")
    render.add_argument("--format", choices=["png", "tif", "exr", "npy"])
    render.add_argument("--encoding", choices=["srgb", "linear"])
    render.add_argument("--quiet", action="store_true")
    render.set_defaults(run=run_render)
    check = commands.add_parser("check", help="validate a dataset; say what it determines")
    check.add_argument("dataset")
    check.add_argument("--known", action="append", metavar="KEY=VALUE",
                       help="a known value, as for fit")
    check.add_argument("--model", default="phong", choices=list(MODELS),
                       help="reflectance model to check for (default: phong)")
    check.set_defaults(run=run_check)
    export = commands.add_parser("export", help="write a fitted material as glTF 2.0 or "
                                                "Mitsuba 3")
    export.add_argument("result", help="a result JSON (or a parameter JSON)")
    export.add_argument("--to", required=True, choices=["gltf", "mitsuba"],
                        help="gltf: a glTF 2.0 document with one pbrMetallicRoughness "
                             "material; mitsuba: a principled BSDF snippet (non-GGX models "
                             "are matched to GGX by least squares first)")
    export.add_argument("--out", help="output file (default: RESULT.gltf or RESULT.xml)")
    export.add_argument("--quiet", action="store_true")
    export.set_defaults(run=run_export)
    _register_import(commands)
    evaluate = commands.add_parser("evaluate", help="predict a dataset's images with a fit's "
                                                    "parameters and measure the error")
    evaluate.add_argument("dataset", help="the dataset (often images held out of the fit)")
    evaluate.add_argument("--params", required=True, help="a result JSON (or parameter JSON)")
    evaluate.add_argument("--out", help="metrics JSON to write (and residual images beside it)")
    evaluate.add_argument("--residuals", metavar="DIR",
                          help="folder for the residual images (default: OUT_residuals)")
    evaluate.add_argument("--quiet", action="store_true")
    evaluate.set_defaults(run=run_evaluate)
    plan = commands.add_parser("plan", help="choose the lights (captures) that make the "
                                            "fitted parameters most certain")
    plan.add_argument("dataset", help="a dataset (or a scene folder) with the geometry and "
                                      "camera; its lights are ignored")
    plan.add_argument("--candidates", required=True, metavar="SPEC",
                      help="candidate lights: hemisphere:N (N directional lights over the "
                           "hemisphere facing the camera), ring:N:ELEVATION (degrees) or "
                           "points:N:DISTANCE (N point lights over that hemisphere, DISTANCE "
                           "from the object's centre)")
    plan.add_argument("--images", type=int, required=True, help="how many captures to choose")
    plan.add_argument("--prior", required=True,
                      help="a parameter JSON (or a result JSON: plan after a first fit); "
                           'with "ranges": {"h": [10, 80], ...} (and "samples": N), a design '
                           "good across them (phongfit.prior_samples)")
    plan.add_argument("--model", choices=list(MODELS),
                      help="reflectance model (default: the prior's)")
    plan.add_argument("--target", metavar="P,Q,...",
                      help="the parameters that matter, e.g. h,rs (default: every free one)")
    plan.add_argument("--criterion", default="A", choices=["A", "D", "minimax"],
                      help="A: sum of relative variances; D: log det; minimax: the largest "
                           "relative standard error (default A)")
    plan.add_argument("--noise", type=float, default=0.01,
                      help="Gaussian noise sigma per linear value (default 0.01)")
    plan.add_argument("--out", required=True, help="folder: scene.json ready for capture, "
                                                   "gbuffer.npz, plan.json, plan.png")
    plan.add_argument("--quiet", action="store_true")
    plan.set_defaults(run=run_plan)
    for plugin in entry_points(group="phongfit.commands"):
        plugin.load()(commands)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.version:
        import phongfit

        print(phongfit.__version__)
        return EXIT_OK
    if not getattr(args, "run", None):
        parser.print_help()
        return EXIT_BAD_INPUT
    _setup_jax(args.float32)
    from ._errors import InputError

    previous = {sig: signal.signal(sig, _Interrupts.handle)
                for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        return _interruptible(args.run, args)
    except InputError as error:
        print(f"phongfit: error: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    finally:  # an in-process caller gets its own handlers back
        for sig, handler in previous.items():
            signal.signal(sig, handler)


if __name__ == "__main__":
    sys.exit(main())
