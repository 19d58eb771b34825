"""`phongfit render`, `check`, `export` and `evaluate`: each parses, calls one library
function and prints."""

from __future__ import annotations

import json
from pathlib import Path

from ..models import MODELS
from ._common import (
    EXIT_NOT_DETERMINED,
    EXIT_OK,
    Interrupts,
    parse_known,
    read_albedo,
    read_params,
)


def run_render(args) -> int:
    import phongfit

    from ..fitting._evaluate import light_intensities
    from ..io._imageio import write_image

    dataset = phongfit.load_dataset(args.dataset)
    params, model = read_params(Path(args.params), "parameter")
    model = args.model or model
    # The material from the file; each light's intensity from the dataset's own known values
    # (times a result's fitted IL_scale where they are relative), else from the file.
    doc = json.loads(Path(args.params).read_text())
    doc = doc if isinstance(doc, dict) else {}
    params, _ = light_intensities(dataset, params, model=model, IL_scale=doc.get("IL_scale"),
                                  stderr=doc.get("stderr"))
    albedo = read_albedo(Path(args.params))  # a textured fit's map, in place of its mean
    out = Path(args.out)
    for entry in dataset.images:
        name = Path(entry.file)
        if args.format:
            name = name.with_suffix("." + args.format)
        image = phongfit.render(params, dataset.scene.single_view(entry.view),
                                lights=entry.lights, model=model, albedo=albedo)
        encoding = args.encoding or entry.encoding
        integer = name.suffix.lower() == ".png"
        bits = _source_bits(dataset.path / entry.file) if not args.format else None
        with Interrupts.writing_outputs():
            write_image(out / name, image, encoding=encoding,
                        bits=bits or (16 if integer else None))
        if not args.quiet:
            print(f"wrote {out / name}")
    return EXIT_OK


def _source_bits(path: Path):
    from ..io._imageio import read_raw

    _, full_range = read_raw(path)
    return {255: 8, 65535: 16}.get(full_range)


def run_check(args) -> int:
    import numpy as np

    import phongfit

    dataset = phongfit.load_dataset(args.dataset)
    scene = dataset.scene
    checked = phongfit.check(dataset, model=args.model, known=parse_known(args.known))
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

    from ..io._export import export_material
    from ..io._imageio import atomic_write_text

    path = Path(args.result)
    params, model = read_params(path, "result")
    material = export_material(params, model, args.to, name=path.stem)
    if args.to == "gltf":  # a minimal glTF 2.0 document holding the one material
        text = json.dumps({"asset": {"version": "2.0", "generator": "phongfit"},
                           "materials": [material]}, indent=2) + "\n"
    else:
        text = material
    out = Path(args.out or path.with_suffix(".gltf" if args.to == "gltf" else ".xml"))
    with Interrupts.writing_outputs():
        atomic_write_text(out, text)
    if not args.quiet:
        print(f"wrote {out}")
    return EXIT_OK


def run_evaluate(args) -> int:
    import phongfit

    from ..io._imageio import atomic_write_text, write_image

    dataset = phongfit.load_dataset(args.dataset)
    path = Path(args.params)
    params, model = read_params(path, "result")
    doc = json.loads(path.read_text())
    doc = doc if isinstance(doc, dict) else {}
    measured = phongfit.evaluate(dataset, params, model=model, IL_scale=doc.get("IL_scale"),
                                 stderr=doc.get("stderr"), albedo=read_albedo(path))
    print(f"{'image':<24} {'values':>8} {'rmse':>11} {'rel. rmse':>11} {'psnr':>8}")
    number = lambda v, spec: "-" if v is None else format(v, spec)  # noqa: E731
    for row in [*measured.images, {"file": "overall", **measured.overall}]:
        print(f"{row['file']:<24} {row['values']:>8} {number(row['rmse'], '.4g'):>11} "
              f"{number(row['relative_rmse'], '.4g'):>11} {number(row['psnr'], '.2f'):>8}")
    if args.out:
        out = Path(args.out)
        folder = Path(args.residuals or out.with_name(out.stem + "_residuals"))
        with Interrupts.writing_outputs():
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


def register(commands) -> None:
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
    evaluate = commands.add_parser("evaluate", help="predict a dataset's images with a fit's "
                                                    "parameters and measure the error")
    evaluate.add_argument("dataset", help="the dataset (often images held out of the fit)")
    evaluate.add_argument("--params", required=True, help="a result JSON (or parameter JSON)")
    evaluate.add_argument("--out", help="metrics JSON to write (and residual images beside it)")
    evaluate.add_argument("--residuals", metavar="DIR",
                          help="folder for the residual images (default: OUT_residuals)")
    evaluate.add_argument("--quiet", action="store_true")
    evaluate.set_defaults(run=run_evaluate)
