"""`phongfit plan`: the captures that make the fitted parameters most certain, written as
a scene ready for capture."""

from __future__ import annotations

import json
from pathlib import Path

from ..models import MODELS
from ._common import EXIT_OK, Interrupts, read_params


def _candidates(text: str, scene):
    import numpy as np

    from .._errors import InputError
    from ..planning._candidates import hemisphere, ring, view_axis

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

    from .._errors import InputError

    base, model = read_params(path, "prior", extra=("ranges", "samples", "seed"))
    doc = json.loads(path.read_text())
    if not isinstance(doc, dict) or "ranges" not in doc:
        return base, model
    try:
        return phongfit.prior_samples(base, doc["ranges"], doc.get("samples", 8),
                                      seed=doc.get("seed", 0)), model
    except InputError as error:
        raise InputError(error.message, file=str(path),
                         field=(error.field or "").removeprefix("prior.")) from None


def _view_list(text: str | None):
    from .._errors import InputError

    if text is None:
        return None
    try:
        return [int(v) for v in text.split(",")]
    except ValueError:
        raise InputError(f"expected view indices such as 0,2,5, got {text!r}",
                         field="--views") from None


def run_plan(args) -> int:
    import phongfit

    from ..io._imageio import atomic_write_text
    from ..io._plot import plan_figure
    from ..io._save import save_capture_plan

    dataset = phongfit.load_dataset(args.dataset)
    scene = dataset.scene
    candidates = _candidates(args.candidates, scene)
    prior, model = _read_prior(Path(args.prior))
    target = None if args.target is None else [t.strip() for t in args.target.split(",")]
    planned = phongfit.plan(scene, candidates, prior=prior, model=args.model or model,
                            images=args.images, target=target, criterion=args.criterion,
                            noise=args.noise, views=_view_list(args.views))
    out = Path(args.out)
    for i, (c, v, row) in enumerate(zip(planned.chosen, planned.views,
                                        planned.to_dict()["after_each_image"])):
        shown = ", ".join(f"{n} {row['stderr'][n]:.3g}" if row["stderr"][n] is not None
                          else f"{n} undetermined" for n in planned.target)
        where = f"view {v}, " if scene.views else ""
        print(f"image {i + 1}: {where}candidate {c}: predicted stderr {shown}")
    with Interrupts.writing_outputs():
        out.mkdir(parents=True, exist_ok=True)
        save_capture_plan(out, scene, planned)
        atomic_write_text(out / "plan.json", json.dumps(
            {"phongfit_version": phongfit.__version__, "model": args.model or model,
             "noise": args.noise, "candidates": args.candidates, **planned.to_dict()},
            indent=2) + "\n")
        plan_figure(planned, candidates, out / "plan.png")
    if not args.quiet:
        print(f"plan written to {out}")
    return EXIT_OK


def register(commands) -> None:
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
    plan.add_argument("--views", metavar="V,W,...",
                      help="a multi-view dataset's views an image may be taken from "
                           "(default: every view; the plan chooses the view of each image)")
    plan.add_argument("--out", required=True, help="folder: scene.json ready for capture, "
                                                   "the G-buffer(s), plan.json, plan.png")
    plan.add_argument("--quiet", action="store_true")
    plan.set_defaults(run=run_plan)
