"""`phongfit fit`: one dataset, or several one after another with a summary."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .._progress import Heartbeat, Progress
from ..models import MODELS, get_model
from ._common import EXIT_BAD_INPUT, EXIT_NOT_DETERMINED, EXIT_OK, Interrupts, parse_known, summary


def run_fit(args) -> int:
    from .._errors import InputError

    paths = _dataset_paths(args.dataset)
    if args.distributed:
        return _fit_distributed(args, paths)
    if len(paths) == 1 and args.out_dir is None:
        return _fit_one(args, paths[0], Path(args.out or "result.json"))
    if args.out is not None:
        raise InputError("with several datasets, give --out-dir (one result per dataset), "
                         "not --out", field="--out")
    if args.plot:
        raise InputError("--plot draws one fit; leave it out with several datasets",
                         field="--plot")
    return _fit_many(args, paths, Path(args.out_dir or "results"))


def _fit_distributed(args, paths: list[str]) -> int:
    """One fit over several processes: every process runs this; process 0 prints and writes
    the result, the others only compute."""
    import phongfit

    from .._errors import InputError

    for given, option in ((len(paths) > 1 or args.out_dir, "several datasets"),
                          (args.plot, "--plot"), (args.texture, "--texture"),
                          (args.devices is not None, "--devices")):
        if given:
            raise InputError(f"a distributed fit takes one dataset, on every device of every "
                             f"process; leave out {option}", field="--distributed")
    me, count = phongfit.initialize_distributed(args.coordinator, args.num_processes,
                                                args.process_id,
                                                timeout=args.distributed_timeout)
    if me == 0 and not args.quiet:
        print(f"distributed fit: {count} processes", file=sys.stderr, flush=True)
    quiet = argparse.Namespace(**{**vars(args), "quiet": args.quiet or me != 0})
    return _fit_one(quiet, paths[0], Path(args.out or "result.json"), write=me == 0)


def _dataset_paths(patterns: list[str]) -> list[str]:
    """The dataset folders: each argument as it is, or, holding a wildcard the shell left
    (quoted), what it matches."""
    import glob

    from .._errors import InputError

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
    from .._errors import InputError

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


def _fit_one(args, path: str, out: Path, write: bool = True) -> int:
    import numpy as np

    import phongfit

    from ..io._imageio import atomic_write_text, write_image

    dataset = phongfit.load_dataset(path)
    if not args.quiet:
        print(f"fitting {path}: {len(dataset.images)} image(s), "
              f"{dataset.scene.num_lights} light(s)", file=sys.stderr, flush=True)
    progress = Progress(args.quiet)
    # A host callback keeps JAX from caching the compiled fit on disk, so the loss history is
    # recorded only for the --plot loss curve; otherwise a heartbeat thread shows progress.
    watch = bool(args.plot)
    options = dict(known=parse_known(args.known), solver=args.solver, gauge=not args.no_gauge)
    if args.holdout is not None:
        options["holdout"] = args.holdout
    if args.devices is not None:
        options["devices"] = args.devices
    choice = None
    if args.texture and (args.model == "auto" or get_model(args.model).texture is None):
        textured = [m for m in MODELS if get_model(m).texture is not None]
        raise phongfit.InputError(f"--texture needs a model with a colour that can be a "
                                  f"per-pixel map ({', '.join(textured)}), not --model "
                                  f"{args.model}", field="--model")
    if args.model == "auto":
        choice = phongfit.select_model(dataset, **options)
        result = choice.best
    else:
        # The dataset's images and G-buffer are handed to the fit, which lets each go once
        # read (a 4096² float64 fit's peak memory); only --plot reads them afterwards.
        with Heartbeat(args.quiet or watch):
            result = phongfit.fit(dataset, model=args.model, texture=args.texture,
                                  callback=progress if watch else None, donate=not args.plot,
                                  **options)
    doc = {"phongfit_version": phongfit.__version__, "dataset": str(path),
           **result.to_dict(), "loss_history": progress.losses}
    if choice is not None:
        doc["model_selection"] = choice.to_dict()
        if not args.quiet:
            print(f"model choice by {choice.criterion}: "
                  + ", ".join(f"{s['model']} {s['score']:.6g}" for s in choice.scores)
                  + f" -> {result.model}")
    if not write:
        return EXIT_OK if result.ok else EXIT_NOT_DETERMINED
    with Interrupts.writing_outputs():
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
        print(summary(result, dataset.truth))
        if result.holdout is not None:
            h = result.holdout
            print(f"held out {len(h['images'])} image(s): rmse {h['rmse']:.4g}, relative "
                  f"rmse {h['relative_rmse']:.4g}")
        print(f"result written to {out}")
    if args.plot:
        from ..io._plot import fit_figure

        with Interrupts.writing_outputs():
            fit_figure(dataset, result, progress.losses, args.plot)
    return EXIT_OK if result.ok else EXIT_NOT_DETERMINED


def register(commands) -> None:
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
                     help="fit a per-pixel colour map (rd for the Phong family, base_color "
                          "for ggx; needs 2+ images with different lights); writes "
                          "RESULT_albedo.exr beside the result")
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
    distributed = fit.add_argument_group(
        "across machines", "one fit over N processes (jax.distributed): start the same command "
        "in each, with its own --process-id; process 0 writes the result. With --distributed "
        "alone, the cluster's environment (SLURM, Open MPI) supplies the rest")
    distributed.add_argument("--distributed", action="store_true",
                             help="take part in a fit over several processes")
    distributed.add_argument("--coordinator", metavar="HOST:PORT",
                             help="the address of process 0, reachable from every process")
    distributed.add_argument("--num-processes", type=int, metavar="N")
    distributed.add_argument("--process-id", type=int, metavar="I", help="0 to N-1")
    distributed.add_argument("--distributed-timeout", type=float, default=300.0, metavar="S",
                             help="seconds to wait for every process at the start "
                                  "(default 300)")
    fit.add_argument("--quiet", action="store_true")
    fit.set_defaults(run=run_fit)
