"""`phongfit import mesh`: a triangle mesh seen by calibrated pinhole cameras, rasterised into
one G-buffer per view with shadows from the mesh, and the multi-view datasets it writes."""

import json
import shutil

import numpy as np
import pytest

import data_synth as ds
import phongfit as pf
from phongfit._cli import main
from phongfit.importers import mesh_capture
from phongfit.models import params_from_dict

trimesh = pytest.importorskip("trimesh")

SIZE = 64


def _camera_file(path, cameras, size=SIZE, lights=None):
    entries = [{"file": f"image{i}.npy", **camera.opencv(size), "width": size, "height": size,
                **({} if lights is None else {"lights": lights[i]})}
               for i, camera in enumerate(cameras)]
    path.write_text(json.dumps({"images": entries}))
    return path


def _lights_file(path, lights):
    path.write_text(json.dumps({"lights": lights}))
    return path


@pytest.fixture(scope="module")
def sphere_files(tmp_path_factory):
    root = tmp_path_factory.mktemp("mesh")
    ds.shape_mesh("sphere").export(root / "sphere.obj")
    camera = ds.Pinhole(eye=(0.6, 0.8, 3.5))
    _camera_file(root / "cameras.json", [camera])
    _lights_file(root / "lights.json", [{"type": "directional", "direction": [0, 0, 1]}])
    return root, camera


@pytest.mark.parametrize("suffix", ["obj", "ply-binary", "ply-ascii", "glb"])
def test_a_mesh_sphere_matches_the_analytic_sphere(sphere_files, tmp_path, suffix):
    """Normals within 1 degree and a mask IoU of at least 0.98 against the ray-cast sphere,
    from each mesh format."""
    root, camera = sphere_files
    mesh = ds.shape_mesh("sphere")
    if suffix == "obj":
        path = root / "sphere.obj"
    elif suffix == "glb":
        path = tmp_path / "sphere.glb"
        mesh.export(path)
    else:
        path = tmp_path / "sphere.ply"
        path.write_bytes(trimesh.exchange.ply.export_ply(
            mesh, encoding="binary" if suffix == "ply-binary" else "ascii"))
    scene = mesh_capture(path, root / "cameras.json", root / "lights.json").scene
    position, normal, mask = ds.gbuffer_arrays([ds.Sphere()], camera, SIZE)
    got = np.asarray(scene.gbuffer.mask)
    assert (got & mask).sum() / (got | mask).sum() >= 0.98
    both = got & mask
    angle = lambda a, b: np.degrees(np.arccos(np.clip(np.sum(a * b, -1), -1, 1)))  # noqa: E731
    # Against the sphere's normal at the same surface point: within 1 degree everywhere;
    # against the analytic ray's own hit, pixel by pixel, too but at the silhouette (where
    # a grazing ray's hit moves far for a small change of surface).
    hit = np.asarray(scene.gbuffer.position)[got]
    on_sphere = hit / np.linalg.norm(hit, axis=-1, keepdims=True)
    assert angle(np.asarray(scene.gbuffer.normal)[got], on_sphere).max() < 1.0
    assert np.percentile(angle(np.asarray(scene.gbuffer.normal)[both], normal[both]), 99) < 1.0
    # The hit points lie on the sphere to within the mesh's chord error (about 1e-3).
    radius = np.linalg.norm(np.asarray(scene.gbuffer.position)[got], axis=-1)
    assert np.abs(radius - 1).max() < 3e-3
    assert np.abs(np.asarray(scene.gbuffer.position)[both] - position[both]).max() < 0.02


def test_face_normals_are_the_triangles_own(sphere_files):
    root, _ = sphere_files
    scene = mesh_capture(root / "sphere.obj", root / "cameras.json", root / "lights.json",
                         normals="face").scene
    mask = np.asarray(scene.gbuffer.mask)
    normal = np.asarray(scene.gbuffer.normal)[mask]
    faces = ds.shape_mesh("sphere").face_normals
    # Every normal is one of the mesh's face normals (the nearest is the same to rounding).
    nearest = np.max(normal @ faces.T, axis=1)
    assert np.all(nearest > 1 - 1e-9)


def _inside_cube_shadow(points, toward):
    """Where the ray from each point toward the light passes through the cube [-0.5, 0.5]^3
    (slab test)."""
    with np.errstate(divide="ignore"):
        inv = 1 / toward
    low = (-0.5 - points) * inv
    high = (0.5 - points) * inv
    near = np.max(np.minimum(low, high), axis=-1)
    far = np.min(np.maximum(low, high), axis=-1)
    return (far >= np.maximum(near, 0)), far - np.maximum(near, 0)


def test_a_cube_casts_its_shadow_on_the_plane_where_the_geometry_says(tmp_path):
    ds.shape_mesh("cube-on-plane").export(tmp_path / "scene.obj")
    toward = np.array([-0.3, 0.7, -0.8]) / np.linalg.norm([-0.3, 0.7, -0.8])
    camera = ds.Pinhole(eye=(0.5, 6.0, 2.5), fov=50)
    _camera_file(tmp_path / "cameras.json", [camera])
    _lights_file(tmp_path / "lights.json",
                 [{"type": "directional", "direction": toward.tolist()}])
    scene = mesh_capture(tmp_path / "scene.obj", tmp_path / "cameras.json",
                         tmp_path / "lights.json").scene
    g = scene.gbuffer
    mask, position = np.asarray(g.mask), np.asarray(g.position)
    on_plane = mask & (np.abs(position[..., 1] + 0.5) < 1e-9)
    points = position[on_plane]
    shadowed, depth = _inside_cube_shadow(points, toward)
    visible = np.asarray(g.visibility)[on_plane][:, 0]
    assert shadowed.sum() > 100 and (~shadowed).sum() > 100
    # Every plane point whose shadow ray clearly passes through the cube (or clearly misses
    # it) is dark (lit); only rays grazing an edge may go either way.
    clear = np.abs(depth) > 1e-3
    assert np.all(visible[clear & shadowed] == 0)
    assert np.all(visible[clear & ~shadowed] == 1)
    # The cube's top face is lit, and its faces away from the light are not (n.l <= 0: no
    # shadow ray is needed to know; the visibility there says whether the mesh blocks it).
    top = mask & (np.abs(position[..., 1] - 0.5) < 1e-9)
    assert np.all(np.asarray(g.visibility)[top][:, 0] == 1)


@pytest.fixture(scope="module")
def two_views(tmp_path_factory):
    root = tmp_path_factory.mktemp("capture") / "sphere"
    ds.write_mesh_capture(root, size=32, views=2, images_per_view=2, seed=3)
    return root


def test_a_two_view_mesh_capture_round_trip_recovers_the_truth(two_views, tmp_path):
    out = tmp_path / "dataset"
    assert main(["import", "mesh", str(two_views / "mesh.obj"), "--cameras",
                 str(two_views / "cameras.json"), "--lights", str(two_views / "lights.json"),
                 "--out", str(out), "--quiet"]) == 0
    doc = json.loads((out / "scene.json").read_text())
    assert doc["format"] == 2 and len(doc["views"]) == 2
    assert [entry["view"] for entry in doc["images"]] == [0, 0, 1, 1]
    dataset = pf.load_dataset(out)
    assert dataset.scene.num_views == 2
    truth = params_from_dict(json.loads((two_views / "truth.json").read_text()))
    known = {"Ia": np.asarray(truth.Ia).tolist(), "IL": np.asarray(truth.IL).tolist()}
    result = pf.fit(dataset, known=known)
    assert result.converged
    for field in ("ra", "rd", "rs", "h"):
        fitted, true = np.asarray(getattr(result.params, field)), np.asarray(getattr(truth,
                                                                                     field))
        assert np.max(np.abs(fitted - true)) < 1e-6 * np.max(np.abs(true)), field
    # Each image is fitted on its own view's pixels only, and none is counted as left out.
    masks = [np.asarray(dataset.scene.crop(dataset.scene.gbuffer.mask, v)) for v in (0, 1)]
    assert result.pixels["used"] == 2 * (masks[0].sum() + masks[1].sum())
    assert result.pixels["masked_out"] == 0 and result.pixels["nonfinite"] == 0
    # evaluate and render work per image, at the image's own view.
    measured = pf.evaluate(dataset, result)
    assert measured.overall["relative_rmse"] < 1e-6
    assert all(image.shape == (32, 32, 3) for image in measured.predicted)
    rendered = tmp_path / "rendered"
    params = tmp_path / "fit.json"
    params.write_text(json.dumps(result.to_dict()))
    assert main(["render", str(out), "--params", str(params), "--out", str(rendered),
                 "--quiet"]) == 0
    again = np.load(rendered / "view1_0.npy")
    assert np.abs(again - np.load(two_views / "view1_0.npy")).max() < 1e-6


def test_model_choice_on_a_multi_view_dataset_scores_the_held_out_image_at_its_view(
        two_views, tmp_path):
    out = tmp_path / "dataset"
    pf.importers.import_mesh(two_views / "mesh.obj", two_views / "cameras.json",
                             two_views / "lights.json", out)
    dataset = pf.load_dataset(out)
    truth = params_from_dict(json.loads((two_views / "truth.json").read_text()))
    known = {"Ia": np.asarray(truth.Ia).tolist(), "IL": np.asarray(truth.IL).tolist()}
    choice = pf.select_model(dataset, known=known, candidates=("blinn-phong", "phong"))
    assert choice.best.model == "phong" and choice.criterion == "held-out rmse"
    scores = {row["model"]: row["score"] for row in choice.scores}
    assert scores["phong"] < 1e-8 < scores["blinn-phong"]


def test_a_view_sees_only_its_own_images(two_views, tmp_path):
    """A fit whose images were swapped between views cannot fit them: the view an image
    names is the view it is fitted at."""
    out = tmp_path / "dataset"
    pf.importers.import_mesh(two_views / "mesh.obj", two_views / "cameras.json",
                             two_views / "lights.json", out)
    doc = json.loads((out / "scene.json").read_text())
    doc["images"][0]["view"], doc["images"][2]["view"] = 1, 0
    doc["images"][0]["lights"], doc["images"][2]["lights"] = (doc["images"][2]["lights"],
                                                              doc["images"][0]["lights"])
    (out / "scene.json").write_text(json.dumps(doc))
    truth = params_from_dict(json.loads((two_views / "truth.json").read_text()))
    known = {"Ia": np.asarray(truth.Ia).tolist(), "IL": np.asarray(truth.IL).tolist()}
    assert pf.fit(pf.load_dataset(out), known=known).rmse > 1e-3


def test_colmap_text_cameras_give_the_json_cameras_g_buffer(sphere_files, tmp_path):
    root, camera = sphere_files
    K, R, t = (np.asarray(camera.opencv(SIZE)[k]) for k in ("K", "R", "t"))
    # R to a quaternion (w, x, y, z); COLMAP's pixel centres are at (j + 0.5, i + 0.5).
    w = np.sqrt(1 + np.trace(R)) / 2
    q = [w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w),
         (R[1, 0] - R[0, 1]) / (4 * w)]
    (tmp_path / "cameras.txt").write_text(
        f"# a comment\n1 PINHOLE {SIZE} {SIZE} "
        + " ".join(repr(float(x)) for x in (K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5))
        + "\n")
    (tmp_path / "images.txt").write_text(
        f"1 {' '.join(repr(float(x)) for x in q)} {' '.join(repr(float(x)) for x in t)} 1 "
        "image0.png\n\n")
    expected = mesh_capture(root / "sphere.obj", root / "cameras.json",
                            root / "lights.json").scene.gbuffer
    got = mesh_capture(root / "sphere.obj", tmp_path, root / "lights.json").scene.gbuffer
    assert np.array_equal(np.asarray(got.mask), np.asarray(expected.mask))
    assert np.abs(np.asarray(got.position) - np.asarray(expected.position)).max() < 1e-9


def test_a_multi_view_dataset_saves_and_loads_unchanged(two_views, tmp_path):
    capture = mesh_capture(two_views / "mesh.obj", two_views / "cameras.json",
                           two_views / "lights.json")
    images = [np.load(path) for path in capture.files]
    out = pf.save_dataset(tmp_path / "d", capture.scene, images, lights=list(capture.lights),
                          files=[p.name for p in capture.files], views=list(capture.views))
    loaded = pf.load_dataset(out)
    assert loaded.scene.views == capture.scene.views
    for name in ("position", "mask", "visibility"):
        assert np.array_equal(np.asarray(getattr(loaded.scene.gbuffer, name)),
                              np.asarray(getattr(capture.scene.gbuffer, name)))
    # Normals are renormalised when a G-buffer is built: a unit vector again, to rounding.
    assert np.abs(np.asarray(loaded.scene.gbuffer.normal)
                  - np.asarray(capture.scene.gbuffer.normal)).max() < 1e-15
    assert np.array_equal(np.asarray(loaded.scene.camera.anchor),
                          np.asarray(capture.scene.camera.anchor))
    for entry, image, view in zip(loaded.images, images, capture.views):
        assert entry.view == view
        # each image held once, at its own view's size (not in the stacked frame)
        assert entry.pixels.shape == image.shape and np.array_equal(entry.pixels, image)


def _broken_dataset(two_views, tmp_path, change):
    out = tmp_path / "d"
    pf.importers.import_mesh(two_views / "mesh.obj", two_views / "cameras.json",
                             two_views / "lights.json", out)
    doc = json.loads((out / "scene.json").read_text())
    change(doc, out)
    (out / "scene.json").write_text(json.dumps(doc))
    return out


@pytest.mark.parametrize("change, words", [
    (lambda d, o: d["images"][0].pop("view"), ["images[0].view", "2 views"]),
    (lambda d, o: d["images"][1].update(view=2), ["images[1].view", "0 to 1"]),
    (lambda d, o: d.update(camera={"eye": [0, 0, 4]}), ["views", "not both"]),
    (lambda d, o: d["views"][1].pop("camera"), ["views[1]"]),
    (lambda d, o: (o / "view_001.npz").unlink(), ["view_001.npz", "does not exist"]),
    (lambda d, o: np.save(o / "view0_0.npy", np.zeros((8, 8, 3))),
     ["view0_0.npy", "8x8", "view 0"]),
])
def test_broken_multi_view_datasets_exit_2_naming_the_field(two_views, tmp_path, capsys,
                                                            change, words):
    out = _broken_dataset(two_views, tmp_path, change)
    assert main(["fit", str(out), "--quiet"]) == 2
    printed = capsys.readouterr()
    text = printed.out + printed.err
    assert "Traceback" not in text
    for word in words:
        assert word in text, (word, text)


def _write_capture(tmp_path, two_views):
    root = tmp_path / "capture"
    shutil.copytree(two_views, root)
    return root


def _edit_json(path, change):
    doc = json.loads(path.read_text())
    change(doc)
    path.write_text(json.dumps(doc))


def _obj_with_bad_face(root):
    text = (root / "mesh.obj").read_text().splitlines()
    line = next(i for i, t in enumerate(text) if t.startswith("f "))
    text[line] = "f 1 2 99999"
    (root / "mesh.obj").write_text("\n".join(text) + "\n")
    return f"line {line + 1}"


@pytest.mark.parametrize("case", ["missing mesh", "bad face", "bad rotation", "bad K",
                                  "missing image", "light out of range", "size mismatch",
                                  "colmap camera missing", "unreadable mesh"])
def test_broken_mesh_captures_exit_2_naming_the_file_and_field(two_views, tmp_path, capsys,
                                                               case):
    root = _write_capture(tmp_path, two_views)
    cameras, lights, mesh = root / "cameras.json", root / "lights.json", root / "mesh.obj"
    words = []
    if case == "missing mesh":
        mesh.unlink()
        words = ["mesh.obj", "does not exist"]
    elif case == "bad face":
        words = ["mesh.obj", _obj_with_bad_face(root), "99999"]
    elif case == "bad rotation":
        _edit_json(cameras, lambda d: d["images"][1].update(R=[[1, 0, 0], [0, 2, 0],
                                                              [0, 0, 1]]))
        words = ["cameras.json", "images[1].R", "rotation"]
    elif case == "bad K":
        _edit_json(cameras, lambda d: d["images"][0].update(K=[[1, 0], [0, 1]]))
        words = ["cameras.json", "images[0].K", "3 x 3"]
    elif case == "missing image":
        (root / "view1_1.npy").unlink()
        words = ["view1_1.npy", "does not exist"]
    elif case == "light out of range":
        _edit_json(cameras, lambda d: d["images"][2].update(lights=[7]))
        words = ["cameras.json", "images[2].lights", "0 to 2"]
    elif case == "size mismatch":
        _edit_json(cameras, lambda d: d["images"][3].update(width=40))
        words = ["view1_1.npy", "32x32", "32x40"]
    elif case == "colmap camera missing":
        (root / "colmap").mkdir()
        (root / "colmap" / "cameras.txt").write_text("1 PINHOLE 32 32 40 40 16 16\n")
        (root / "colmap" / "images.txt").write_text("1 1 0 0 0 0 0 4 2 view0_0.npy\n\n")
        cameras = root / "colmap"
        words = ["images.txt", "line 1", "camera 2"]
    elif case == "unreadable mesh":
        mesh = root / "mesh.ply"
        mesh.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 3\n")
        words = ["mesh.ply"]
    code = main(["import", "mesh", str(mesh), "--cameras", str(cameras), "--lights",
                 str(lights), "--out", str(tmp_path / "out"), "--image-dir", str(root)])
    printed = capsys.readouterr()
    text = printed.out + printed.err
    assert code == 2, text
    assert "Traceback" not in text
    for word in words:
        assert word in text, (word, text)
    assert not (tmp_path / "out").exists()


def test_without_trimesh_the_message_says_which_pip_install(monkeypatch, two_views,
                                                            tmp_path, capsys):
    import builtins

    real = builtins.__import__

    def no_trimesh(name, *args, **kwargs):
        if name == "trimesh" or name.startswith("trimesh."):
            raise ImportError(name)
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_trimesh)
    code = main(["import", "mesh", str(two_views / "mesh.obj"), "--cameras",
                 str(two_views / "cameras.json"), "--lights", str(two_views / "lights.json"),
                 "--out", str(tmp_path / "out")])
    assert code == 2
    assert "pip install 'phongfit[mesh]'" in capsys.readouterr().err


def test_a_multi_view_scene_is_fitted_from_its_dataset_not_bare(two_views):
    capture = mesh_capture(two_views / "mesh.obj", two_views / "cameras.json",
                           two_views / "lights.json")
    images = [capture.scene.lift(np.load(p), v) for p, v in zip(capture.files, capture.views)]
    with pytest.raises(pf.InputError, match="each belong to one view"):
        pf.fit(capture.scene, images, lights=list(capture.lights))


def test_synth_writes_a_mesh_capture_that_imports_and_fits(tmp_path, capsys):
    capture, out = tmp_path / "capture", tmp_path / "dataset"
    assert main(["synth", "sphere", "--layout", "mesh", "--views", "3", "--size", "24",
                 "--out", str(capture)]) == 0
    assert main(["import", "mesh", str(capture / "mesh.obj"), "--cameras",
                 str(capture / "cameras.json"), "--lights", str(capture / "lights.json"),
                 "--out", str(out), "--quiet"]) == 0
    assert len(json.loads((out / "scene.json").read_text())["views"]) == 3
    assert main(["synth", "sphere", "--layout", "mesh", "--noise", "0.1", "--out",
                 str(tmp_path / "noisy")]) == 2
    assert "--noise" in capsys.readouterr().err


def test_a_multi_view_holdout_predicts_the_held_out_views_images(two_views, tmp_path):
    out = tmp_path / "dataset"
    pf.importers.import_mesh(two_views / "mesh.obj", two_views / "cameras.json",
                             two_views / "lights.json", out)
    truth = params_from_dict(json.loads((two_views / "truth.json").read_text()))
    known = {"Ia": np.asarray(truth.Ia).tolist(), "IL": np.asarray(truth.IL).tolist()}
    result = pf.fit(pf.load_dataset(out), known=known, holdout=2)
    # Images 1 and 3 (one of each view) are held out and predicted at their own views.
    assert result.holdout["images"] == ["view0_1.npy", "view1_1.npy"]
    assert result.holdout["relative_rmse"] < 1e-6
