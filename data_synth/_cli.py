"""The `phongfit synth` and `phongfit demo` commands (registered through the
`phongfit.commands` entry point group)."""

from __future__ import annotations

import tempfile
from pathlib import Path

from phongfit import MODELS

from ._synth import LIGHT_PRESETS, MATERIALS, SHAPES


def register_synth(commands) -> None:
    synth = commands.add_parser("synth", help="write a synthetic dataset with truth.json")
    synth.add_argument("shape", choices=SHAPES, help="the object seen")
    synth.add_argument("--lights", type=int, default=3,
                       help="number of lights (default 3; any number >= 1)")
    synth.add_argument("--size", type=int, default=256,
                       help="image width and height in pixels, 8 to 4096 (default 256)")
    synth.add_argument("--noise", type=float, default=0.0,
                       help="Gaussian read-noise sigma on linear values (default 0)")
    synth.add_argument("--seed", type=int, default=0,
                       help="random seed of the lights, material and noise (default 0)")
    synth.add_argument("--material", choices=sorted(MATERIALS),
                       help="a preset material (default: a random one, seeded)")
    synth.add_argument("--capture", choices=["single", "stereo"], default="single",
                       help="single: one image with every light on; stereo: one image per "
                            "light (default single)")
    synth.add_argument("--format", choices=["png", "tif", "exr", "npy"], default="png",
                       help="image files: png (integer), tif (integer at --bits), exr and npy "
                            "(float, linear) (default png)")
    synth.add_argument("--bits", type=int, choices=[8, 16], default=16,
                       help="bit depth of png and tif images, sRGB-encoded (default 16)")
    synth.add_argument("--light-preset", choices=sorted(LIGHT_PRESETS),
                       help="named light placement (overrides --lights)")
    synth.add_argument("--model", choices=list(MODELS), default="phong",
                       help="reflectance model the images are rendered with (default phong)")
    synth.add_argument("--shadows", action="store_true",
                       help="cast shadows (analytic shapes only)")
    synth.add_argument("--layout", choices=["dataset", "diligent", "mesh"], default="dataset",
                       help="dataset: phongfit's format; diligent: a DiLiGenT photometric-"
                            "stereo object folder (orthographic, one directional light per "
                            "image, 16-bit linear PNG, Normal_gt.mat; for `phongfit import "
                            "diligent`; needs scipy); mesh: a sphere mesh seen by --views "
                            "pinhole cameras, with cameras.json and lights.json (for "
                            "`phongfit import mesh`; needs trimesh) (default dataset)")
    synth.add_argument("--views", type=int, default=2,
                       help="cameras of a --layout mesh capture, on a ring (default 2)")
    synth.add_argument("--overwrite", action="store_true",
                       help="replace OUT if it exists")
    synth.add_argument("--out", required=True, help="dataset folder to write")
    synth.set_defaults(run=run_synth)


def _check_ranges(args) -> None:
    from phongfit import InputError

    if args.lights < 1:
        raise InputError("expected at least 1 light", field="--lights")
    if not 8 <= args.size <= 4096:
        raise InputError("expected a size from 8 to 4096", field="--size")
    if args.noise < 0:
        raise InputError("the noise must be >= 0", field="--noise")


def run_synth(args) -> int:
    from ._write import write_dataset

    _check_ranges(args)
    if args.layout == "diligent":
        return _run_diligent(args)
    if args.layout == "mesh":
        return _run_mesh(args)
    path = write_dataset(args.out, args.shape, size=args.size, num_lights=args.lights,
                         noise=args.noise, seed=args.seed, material=args.material,
                         capture=args.capture, bits=args.bits, file_format=args.format,
                         shadows=args.shadows, light_preset=args.light_preset,
                         model=args.model,
                         overwrite=args.overwrite)
    print(f"wrote {path}")
    return 0


def _run_diligent(args) -> int:
    from phongfit import InputError

    from ._diligent import write_diligent

    for option, value, default in (("--format", args.format, "png"), ("--bits", args.bits, 16),
                                   ("--capture", args.capture, "single"),
                                   ("--light-preset", args.light_preset, None),
                                   ("--shadows", args.shadows, False)):
        if value != default:
            raise InputError("the DiLiGenT layout is one directional light per image in "
                             f"16-bit PNG, unshadowed; leave {option} out", field=option)
    path = write_diligent(args.out, args.shape, size=args.size, num_lights=args.lights,
                          noise=args.noise, seed=args.seed, material=args.material,
                          model=args.model, overwrite=args.overwrite)
    print(f"wrote {path}")
    return 0


def _run_mesh(args) -> int:
    from phongfit import InputError

    from ._mesh_capture import write_mesh_capture

    for option, value, default in (("--format", args.format, "png"), ("--bits", args.bits, 16),
                                   ("--capture", args.capture, "single"),
                                   ("--light-preset", args.light_preset, None),
                                   ("--model", args.model, "phong"),
                                   ("--noise", args.noise, 0.0)):
        if value != default:
            raise InputError("a mesh capture is noise-free Phong in linear float images, one "
                             f"light on per image; leave {option} out", field=option)
    if args.shape != "sphere":
        raise InputError("a mesh capture is of the sphere", field="shape")
    if args.views < 1:
        raise InputError("expected at least 1 view", field="--views")
    root = Path(args.out)
    if root.exists() and any(root.iterdir()) and not args.overwrite:
        raise InputError("the folder exists and is not empty (pass --overwrite)",
                         file=str(root))
    path = write_mesh_capture(root, size=args.size, views=args.views, seed=args.seed,
                              material=MATERIALS[args.material] if args.material else None)
    print(f"wrote {path}")
    return 0


def register_demo(commands) -> None:
    demo = commands.add_parser("demo", help="synthesise a dataset, fit it, show truth beside "
                                            "the estimate (needs nothing on disk)")
    demo.add_argument("--size", type=int, default=128)
    demo.add_argument("--noise", type=float, default=0.002)
    demo.set_defaults(run=run_demo)


def run_demo(args) -> int:
    import phongfit
    from phongfit._cli._common import summary as _summary

    from ._write import write_dataset

    with tempfile.TemporaryDirectory() as tmp:
        # Intensities low enough that the glossy highlight does not clip.
        path = write_dataset(Path(tmp) / "demo", "sphere", size=args.size, num_lights=3,
                             noise=args.noise, seed=0, material="glossy-plastic",
                             intensity=(0.2, 0.5))
        dataset = phongfit.load_dataset(path)
        print(f"demo: a {args.size}x{args.size} glossy sphere, 3 point lights, noise "
              f"{args.noise}, 16-bit sRGB PNG; Ia and IL[0] known")
        result = phongfit.fit(dataset)
        print(_summary(result, dataset.truth))
    return 0 if result.ok else 1
