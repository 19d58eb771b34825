"""Camera RAW files (rawpy, LibRaw): read linear, with the camera's black and white levels."""

import json

import numpy as np
import pytest
from helpers import scene, truth

import data_synth as ds
import phongfit as pf
from phongfit._cli import main

pytest.importorskip("rawpy")

BLACK, WHITE = 512, 16383
STEP = 1 / (WHITE - BLACK)  # one raw code, in linear units


def _ramp(height=32, width=40):
    """A smooth linear RGB image (demosaicing is exact to rounding on it, away from the
    border)."""
    image = np.empty((height, width, 3))
    image[...] = [0.6, 0.3, 0.1]
    return image * np.linspace(0.5, 1, width)[None, :, None]


def test_a_dng_reads_linear_between_its_black_and_white_levels(tmp_path):
    image = _ramp()
    path = ds.write_dng(tmp_path / "ramp.dng", image, black=BLACK, white=WHITE)
    pixels, full_range = pf.read_image_and_range(path)
    assert full_range == 65535  # an integer file: it saturates at 1
    inner = (slice(2, -2), slice(2, -2))
    # The raw codes are black + value * (white - black), rounded: the reading inverts it
    # to within a code (and LibRaw's rounding to 16 bits), not sRGB-decoded, not brightened,
    # not white-balanced.
    assert np.abs(pixels[inner] - image[inner]).max() < 1.5 * STEP
    # The white level reads as 1 (saturated), the black level as 0.
    ends = np.zeros_like(image)
    ends[:, 20:] = 1.0
    pixels, _ = pf.read_image_and_range(ds.write_dng(tmp_path / "ends.dng", ends,
                                                     black=BLACK, white=WHITE))
    assert np.abs(pixels[4:-4, 4:16]).max() < STEP
    assert np.abs(pixels[4:-4, 24:-4] - 1).max() < STEP


def test_a_raw_file_cannot_be_declared_srgb(tmp_path):
    path = ds.write_dng(tmp_path / "ramp.dng", _ramp())
    with pytest.raises(pf.InputError, match="linear"):
        pf.read_image_and_range(path, "srgb")


def test_a_dataset_of_dng_images_fits(tmp_path):
    """A rendered sphere stored as DNG fits near the truth, within what the 14-bit codes and
    the demosaic's interpolation leave, once the silhouette is left out: demosaicing mixes
    each pixel with its neighbours, and at the silhouette those are the background (a
    mask eroded by 2 pixels: at 48² the worst masked value is off by 0.23, the worst
    inside that by 0.02)."""
    from scipy.ndimage import binary_erosion

    sc = scene(size=48)
    params = truth(h=8.0)
    lights = [[0], [1], [2]]
    images = [np.asarray(pf.render(params, sc, lights=on)) for on in lights]
    exact = pf.save_dataset(tmp_path / "exact", sc, images, lights=lights,
                            files=[f"{i}.npy" for i in range(3)])
    doc = json.loads((exact / "scene.json").read_text())
    for i, image in enumerate(images):
        ds.write_dng(exact / f"{i}.dng", np.clip(image, 0, 1), black=BLACK, white=WHITE)
        doc["images"][i]["file"] = f"{i}.dng"
    (exact / "scene.json").write_text(json.dumps(doc))
    dataset = pf.load_dataset(exact)
    assert all(entry.encoding == "linear" for entry in dataset.images)
    known = {"Ia": np.asarray(params.Ia).tolist(), "IL": np.asarray(params.IL).tolist()}
    inner = binary_erosion(np.asarray(sc.gbuffer.mask), iterations=2)
    result = pf.fit(dataset, known=known, mask=inner)
    assert result.converged
    assert abs(float(result.params.h) / float(params.h) - 1) < 0.01
    np.testing.assert_allclose(np.asarray(result.params.rd), np.asarray(params.rd), rtol=0.01)
    out = tmp_path / "fit.json"
    assert main(["fit", str(exact), "--out", str(out), "--quiet"]) == 0


def test_without_rawpy_the_message_says_which_pip_install(tmp_path, monkeypatch):
    import builtins

    path = ds.write_dng(tmp_path / "ramp.dng", _ramp())
    real = builtins.__import__

    def no_rawpy(name, *args, **kwargs):
        if name == "rawpy":
            raise ImportError(name)
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_rawpy)
    with pytest.raises(pf.InputError, match=r"pip install 'phongfit\[raw\]'"):
        pf.read_image_and_range(path)


def test_a_broken_raw_file_names_itself(tmp_path):
    path = tmp_path / "broken.nef"
    path.write_bytes(b"not a raw file at all" * 10)
    with pytest.raises(pf.InputError, match="cannot read the image") as caught:
        pf.read_image_and_range(path)
    assert "broken.nef" in str(caught.value)
