"""`phongfit import diligent`: the DiLiGenT photometric-stereo layout into a dataset."""

import json
import shutil

import numpy as np
import pytest

import data_synth as ds
import phongfit as pf
from phongfit._cli import main
from phongfit.importers import import_diligent
from phongfit.models import params_from_dict

HALF_CODE = 0.5 / 65535


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    """A 24x24 sphere seen by 6 lights, written in the DiLiGenT layout by data_synth."""
    root = tmp_path_factory.mktemp("diligent") / "sphere"
    ds.write_diligent(root, size=24, num_lights=6, seed=2)
    return root


def _truth(capture):
    return params_from_dict(json.loads((capture / "truth.json").read_text()))


def test_the_imported_dataset_reproduces_the_capture(capture, tmp_path):
    """The truth rendered on the imported geometry and lights gives every image to within
    the half code of 16-bit quantisation (so the frame, normals, lights and intensities all
    came across), and the fit recovers the truth as far as that quantisation allows."""
    path = import_diligent(capture, tmp_path / "d")
    dataset = pf.load_dataset(path)
    truth = _truth(capture)
    mask = np.asarray(dataset.scene.gbuffer.mask)
    assert dataset.known["IL_scale"] == "free" and len(dataset.images) == 6
    for k, entry in enumerate(dataset.images):
        assert entry.lights == (k,)
        rendered = np.asarray(pf.render(truth, dataset.scene, lights=entry.lights))
        assert np.max(np.abs(rendered - entry.pixels)[mask]) <= HALF_CODE * (1 + 1e-9)
    result = pf.fit(dataset)
    phong = pf.get_model("phong")
    # Quantisation is not noise on flat regions: every unlit pixel holds the same rounded
    # ambient value (up to half a code in ~1300), which bounds ra's error near 4e-4.
    np.testing.assert_allclose(phong.to_vector(result.params), phong.to_vector(truth),
                               rtol=5e-4)
    np.testing.assert_allclose(result.IL_scale, 1.0, rtol=1e-12)


def _lambert_capture(root, light):
    """A hand-written DiLiGenT folder, independent of data_synth: a unit sphere, row 0 at the
    top, y up, one light; the image is max(N.L, 0) (rd = 1, white light of intensity 1)."""
    root.mkdir()
    size = 21
    y, x = np.mgrid[size // 2:-size // 2:-1, -(size // 2):size // 2 + 1] / (size // 2 + 0.5)
    inside = x**2 + y**2 < 1
    normal = np.stack([x, y, np.sqrt(np.clip(1 - x**2 - y**2, 0, 1))], -1) * inside[..., None]
    light = np.asarray(light, float) / np.linalg.norm(light)
    image = np.clip(normal @ light, 0, None)[..., None] * np.ones(3)
    pf.write_image(root / "001.png", image, encoding="linear", bits=16)
    pf.write_image(root / "mask.png", np.repeat(inside[..., None], 3, -1).astype(float),
                   encoding="linear", bits=8)
    from scipy.io import savemat

    savemat(str(root / "Normal_gt.mat"), {"Normal_gt": normal})
    (root / "filenames.txt").write_text("001.png\n")
    (root / "light_directions.txt").write_text(" ".join(map(str, light)) + "\n")
    (root / "light_intensities.txt").write_text("1 1 1\n")
    return root, image, inside


def test_a_light_from_plus_x_and_plus_y_lights_the_upper_right(tmp_path):
    root, image, inside = _lambert_capture(tmp_path / "c", [1.0, 1.0, 0.6])
    dataset = pf.load_dataset(import_diligent(root, tmp_path / "d"))
    rows, cols = np.nonzero(dataset.images[0].pixels[..., 0] == dataset.images[0].pixels[
        ..., 0].max())
    assert rows.mean() < 10 and cols.mean() > 10  # upper right in the image
    lambert = pf.PhongParams(ra=0.0, rd=1.0, rs=0.0, h=1.0, Ia=0.0, IL=[[1.0] * 3])
    rendered = np.asarray(pf.render(lambert, dataset.scene))
    assert np.max(np.abs(rendered - image)[inside]) <= HALF_CODE * (1 + 1e-9)
    # The world's y is up: an image row above the centre has a larger y position.
    position = np.asarray(dataset.scene.gbuffer.position)
    assert position[0, 10, 1] > position[20, 10, 1] and position[10, 20, 0] > 0


def test_a_split_keeps_every_light_and_selects_its_own(capture, tmp_path):
    assert main(["import", "diligent", str(capture), "--out", str(tmp_path / "odd"),
                 "--every", "2", "--offset", "1", "--quiet"]) == 0
    assert main(["import", "diligent", str(capture), "--out", str(tmp_path / "some"),
                 "--images", "0,5", "--quiet"]) == 0
    odd = json.loads((tmp_path / "odd" / "scene.json").read_text())
    some = json.loads((tmp_path / "some" / "scene.json").read_text())
    assert len(odd["lights"]) == len(some["lights"]) == 6
    assert [e["lights"] for e in odd["images"]] == [[1], [3], [5]]
    assert [e["file"] for e in some["images"]] == ["001.png", "006.png"]
    assert odd["lights"] == some["lights"]


def _broken(capture, tmp_path, change):
    root = tmp_path / "broken"
    shutil.copytree(capture, root)
    change(root)
    return root


def _replace_line(name, number, text):
    def change(root):
        lines = (root / name).read_text().splitlines()
        lines[number] = text
        (root / name).write_text("\n".join(lines) + "\n")
    return change


def _drop_line(name):
    def change(root):
        lines = (root / name).read_text().splitlines()
        (root / name).write_text("\n".join(lines[:-1]) + "\n")
    return change


def _nan_normal(root):
    from scipy.io import loadmat, savemat

    normal = loadmat(str(root / "Normal_gt.mat"))["Normal_gt"]
    normal[12, 12] = np.nan
    savemat(str(root / "Normal_gt.mat"), {"Normal_gt": normal})


BROKEN = {
    "missing filenames.txt": (lambda r: (r / "filenames.txt").unlink(), "filenames.txt"),
    "missing image": (lambda r: (r / "003.png").unlink(), "003.png"),
    "a line too few": (_drop_line("light_directions.txt"), "light_directions.txt"),
    "not numbers": (_replace_line("light_intensities.txt", 2, "1 one 1"),
                    "light_intensities.txt, field 'line 3'"),
    "not unit length": (_replace_line("light_directions.txt", 4, "0.5 0.5 0.5"),
                        "light_directions.txt, field 'line 5'"),
    "mask size": (lambda r: pf.write_image(r / "mask.png", np.ones((10, 12, 3)),
                                           encoding="linear", bits=8), "mask.png"),
    "NaN normal": (_nan_normal, "Normal_gt.mat"),
    "unreadable mat": (lambda r: (r / "Normal_gt.mat").write_bytes(b"not a MATLAB file"),
                       "Normal_gt.mat"),
    "no normals": (lambda r: (r / "Normal_gt.mat").unlink(), "normals"),
}


@pytest.mark.parametrize("case", list(BROKEN))
def test_each_broken_capture_exits_2_naming_the_file(case, capture, tmp_path, capsys):
    change, where = BROKEN[case]
    root = _broken(capture, tmp_path, change)
    code = main(["import", "diligent", str(root), "--out", str(tmp_path / "out")])
    message = capsys.readouterr().err
    assert code == 2 and where in message, message
    assert "Traceback" not in message and not (tmp_path / "out").exists()


@pytest.mark.parametrize("options", [["--images", "0,9"], ["--images", "a,b"],
                                     ["--every", "2", "--offset", "2"],
                                     ["--every", "2", "--images", "1"]])
def test_a_bad_selection_exits_2(options, capture, tmp_path, capsys):
    code = main(["import", "diligent", str(capture), "--out", str(tmp_path / "o"), *options])
    assert code == 2 and "--" in capsys.readouterr().err


def test_evaluate_measures_held_out_images_as_by_hand(capture, tmp_path):
    """Fit the even images, evaluate the odd ones from the CLI; the relative RMSE equals
    one computed here from the files: the material and IL_scale from the result JSON, each
    light's intensity from the held-out dataset's light_intensities (relative) times the
    scale, over the masked unsaturated pixels."""
    rng = np.random.default_rng(0)
    noisy = tmp_path / "noisy"
    shutil.copytree(capture, noisy)
    for name in ("002.png", "004.png", "006.png"):  # noise where the held-out images are
        image = pf.read_image(noisy / name, "linear")
        pf.write_image(noisy / name, image + rng.normal(0, 0.01, image.shape),
                       encoding="linear", bits=16)
    for offset, name in ((0, "train"), (1, "test")):
        assert main(["import", "diligent", str(noisy), "--out", str(tmp_path / name),
                     "--every", "2", "--offset", str(offset), "--quiet"]) == 0
    result = tmp_path / "r.json"
    assert main(["fit", str(tmp_path / "train"), "--quiet", "--out", str(result)]) == 0
    metrics = tmp_path / "m.json"
    assert main(["evaluate", str(tmp_path / "test"), "--params", str(result), "--out",
                 str(metrics), "--quiet"]) == 0
    doc = json.loads(result.read_text())
    params = params_from_dict(doc["params"])
    scene = json.loads((tmp_path / "test" / "scene.json").read_text())
    ratios = np.asarray(scene["known"]["IL"])
    lit = pf.PhongParams(params.ra, params.rd, params.rs, params.h, params.Ia,
                         ratios * np.asarray(doc["IL_scale"]))
    dataset = pf.load_dataset(tmp_path / "test")
    mask = np.asarray(dataset.scene.gbuffer.mask)
    squared, energy = 0.0, 0.0
    for entry in scene["images"]:
        observed = pf.read_image(tmp_path / "test" / entry["file"], "linear")
        predicted = np.asarray(pf.render(lit, dataset.scene, lights=entry["lights"]))
        usable = mask & np.all(observed < 1, axis=-1)
        squared += np.sum((predicted - observed)[usable] ** 2)
        energy += np.sum(observed[usable] ** 2)
    measured = json.loads(metrics.read_text())
    assert measured["overall"]["relative_rmse"] == pytest.approx(np.sqrt(squared / energy),
                                                                 rel=1e-12)
    assert 0.01 < measured["overall"]["relative_rmse"] < 0.2  # the noise shows
    residual = pf.read_image(tmp_path / "m_residuals" / "002.exr")
    assert np.all(np.isnan(residual[~mask])) and np.all(np.isfinite(residual[mask]))
    # render takes the lights the same way: the held-out images, as predicted here.
    assert main(["render", str(tmp_path / "test"), "--params", str(result), "--out",
                 str(tmp_path / "r"), "--format", "npy", "--quiet"]) == 0
    np.testing.assert_allclose(np.load(tmp_path / "r" / "004.npy"),
                               np.asarray(pf.render(lit, dataset.scene, lights=[3])),
                               rtol=1e-12, atol=1e-15)


def test_evaluate_names_a_light_known_nowhere(capture, tmp_path, capsys):
    """A fit that never saw light 1 and a dataset that does not know it: exit 2, naming
    the light."""
    import_diligent(capture, tmp_path / "d")
    doc = json.loads((tmp_path / "d" / "scene.json").read_text())
    doc["known"] = {}
    (tmp_path / "d" / "scene.json").write_text(json.dumps(doc))
    dataset = pf.load_dataset(tmp_path / "d")
    train = pf.Dataset(dataset.path, dataset.scene, dataset.images[:1],
                       {"IL": [[1.0] * 3] + [None] * 5}, None, dataset.encoding)
    result = pf.fit(train)
    out = tmp_path / "r.json"
    out.write_text(json.dumps(result.to_dict()))
    code = main(["evaluate", str(tmp_path / "d"), "--params", str(out)])
    assert code == 2 and "IL[1]" in capsys.readouterr().err


def test_fit_holdout_reports_the_error_on_the_images_left_out(capture, tmp_path):
    dataset = pf.load_dataset(import_diligent(capture, tmp_path / "d"))
    result = pf.fit(dataset, holdout=3)
    assert result.holdout["images"] == ["003.png", "006.png"]
    assert result.pixels["used"] == 4 * int(np.asarray(dataset.scene.gbuffer.mask).sum())
    alone = pf.evaluate(pf.Dataset(dataset.path, dataset.scene,
                                   (dataset.images[2], dataset.images[5]), dataset.known,
                                   None, dataset.encoding), result)
    assert result.holdout["rmse"] == alone.overall["rmse"] < 1e-5
    with pytest.raises(pf.InputError):
        pf.fit(dataset, holdout=1)
