"""`phongfit import diligent|mesh`: a capture in another layout, written as a dataset."""

from __future__ import annotations

from ._common import EXIT_OK


def _image_list(text: str | None):
    from .._errors import InputError

    if text is None:
        return None
    try:
        return [int(x) for x in text.split(",")]
    except ValueError:
        raise InputError(f"expected image numbers separated by commas (0-based, in "
                         f"filenames.txt order), e.g. 0,2,4; got {text!r}",
                         field="--images") from None


def run_import_diligent(args) -> int:
    from ..importers import import_diligent

    # The dataset is written beside OUT and renamed into place: an interrupt leaves none.
    path = import_diligent(args.source, args.out, images=_image_list(args.images),
                           every=args.every, offset=args.offset, overwrite=args.overwrite)
    if not args.quiet:
        print(f"wrote {path}")
    return EXIT_OK


def run_import_mesh(args) -> int:
    from ..importers import import_mesh

    path = import_mesh(args.mesh, args.cameras, args.lights, args.out,
                       image_dir=args.image_dir, normals=args.normals,
                       shadows=not args.no_shadows, encoding=args.encoding,
                       overwrite=args.overwrite)
    if not args.quiet:
        print(f"wrote {path}")
    return EXIT_OK


def register(commands) -> None:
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

