"""Real-capture features: near lights that fall off with distance, HDR input, relative light
calibration, held-out evaluation."""

import json

import numpy as np
import pytest
from helpers import MODEL_CASES, scene, single_pixel_scene, truth

import phongfit as pf


def test_inverse_square_falloff_divides_by_the_squared_distance():
    """One pixel at the origin, a light at distance 2 along its normal: the diffuse term is
    IL * rd / 4 with falloff and IL * rd without."""
    params = pf.PhongParams(ra=0.0, rd=[0.5, 0.6, 0.7], rs=0.0, h=10.0, Ia=0.0,
                            IL=[[0.8, 0.8, 0.8]])
    out = {}
    for falloff in ("none", "inverse-square"):
        sc = single_pixel_scene([0, 0, 1], [0, 0, 1], [pf.PointLight([0, 0, 2.0], falloff)])
        out[falloff] = np.asarray(pf.render(params, sc))[0, 0]
    np.testing.assert_allclose(out["none"], 0.8 * np.array([0.5, 0.6, 0.7]), rtol=1e-14)
    np.testing.assert_allclose(out["inverse-square"], out["none"] / 4, rtol=1e-14)


@pytest.mark.parametrize("case", MODEL_CASES, ids=[case[0] for case in MODEL_CASES])
def test_every_model_divides_each_light_by_its_squared_distance(case):
    """Three lights at distances 2, 3 and 0.5 from a pixel, each alone: without ambient
    light, the falloff divides each image by d^2."""
    name, params, _ = case
    spec = pf.get_model(name)
    params = spec.from_vector(spec.to_vector(params).at[spec.index("Ia", 3)].set(0.0), 3)
    where = ([0.3, 0, 2.0], [0, 0.4, 3.0], [0.1, 0.1, 0.5])
    for k, position in enumerate(where):
        out = {}
        for falloff in ("none", "inverse-square"):
            lights = [pf.PointLight(p, falloff) for p in where]
            sc = single_pixel_scene([0, 0, 1], [0.2, 0, 1], lights)
            out[falloff] = np.asarray(pf.render(params, sc, lights=[k], model=name))[0, 0]
        assert np.all(out["none"] > 0)
        np.testing.assert_allclose(out["inverse-square"],
                                   out["none"] / np.sum(np.square(position)), rtol=1e-13)


@pytest.mark.parametrize("model", ["phong", pytest.param("ggx", marks=pytest.mark.slow)])
def test_near_lights_with_falloff_fit_to_the_truth(model):
    """Lights within one radius of a unit sphere's surface: the intensity varies across the
    object by a factor of several, and the fit that knows the falloff recovers the truth."""
    base = scene(size=20)
    lights = [pf.PointLight(p, "inverse-square")
              for p in ([0.6, 0.5, 1.6], [-1.2, 0.3, 1.0], [0.2, -1.4, 1.1])]
    sc = pf.Scene(base.camera, lights, base.gbuffer)
    params = (truth() if model == "phong" else
              pf.GGXParams([0.8, 0.5, 0.3], 0.35, 0.4, [0.2, 0.15, 0.1], 0.3,
                           np.asarray(truth().IL) * 3))
    images = [np.asarray(pf.render(params, sc, lights=[k], model=model)) for k in range(3)]
    result = pf.fit(sc, images, lights=[[0], [1], [2]], model=model,
                    known={"Ia": 0.3, "IL": [np.asarray(params.IL[0]).tolist(), None, None]})
    spec = pf.get_model(model)
    np.testing.assert_allclose(spec.to_vector(result.params), spec.to_vector(params),
                               rtol=1e-6)


def test_falloff_round_trips_through_the_dataset(tmp_path):
    base = scene(size=12)
    sc = pf.Scene(base.camera, [pf.PointLight([0, 0, 3.0], "inverse-square"),
                                pf.PointLight([1.0, 0, 3.0])], base.gbuffer)
    image = np.asarray(pf.render(truth(2), sc))
    pf.save_dataset(tmp_path / "d", sc, [image], files=["a.npy"])
    doc = json.loads((tmp_path / "d" / "scene.json").read_text())
    assert doc["lights"][0]["falloff"] == "inverse-square" and doc["format"] == 2
    assert "falloff" not in doc["lights"][1]  # version-1 readers see nothing new
    loaded = pf.load_dataset(tmp_path / "d")
    assert [light.falloff for light in loaded.scene.lights] == ["inverse-square", "none"]


@pytest.mark.parametrize("light, field", [
    ({"type": "point", "position": [0, 0, 3], "falloff": "cubic"}, "lights[0].falloff"),
    ({"type": "directional", "direction": [0, 0, 1], "falloff": "inverse-square"},
     "lights[0].falloff"),
])
def test_a_bad_falloff_names_the_light(tmp_path, light, field):
    base = scene(size=12)
    pf.save_dataset(tmp_path / "d", base, [np.zeros((12, 12, 3))], files=["a.npy"])
    doc = json.loads((tmp_path / "d" / "scene.json").read_text())
    doc["lights"][0] = light
    (tmp_path / "d" / "scene.json").write_text(json.dumps(doc))
    with pytest.raises(pf.InputError) as error:
        pf.load_dataset(tmp_path / "d")
    assert error.value.field == field


def _hdr_dataset(tmp_path, saturation=None):
    """Three EXR images of a sphere whose brightest values are near 50."""
    sc = scene(size=20)
    params = truth()
    params = pf.PhongParams(params.ra, params.rd, params.rs, params.h, params.Ia,
                            np.asarray(params.IL) * 60)
    images = [np.asarray(pf.render(params, sc, lights=[k])) for k in range(3)]
    path = pf.save_dataset(tmp_path / "hdr", sc, images, lights=[[0], [1], [2]],
                           files=[f"im{k}.exr" for k in range(3)],
                           known={"Ia": 0.3, "IL": [np.asarray(params.IL[0]).tolist(), None,
                                                    None]})
    if saturation is not None:
        doc = json.loads((path / "scene.json").read_text())
        (path / "scene.json").write_text(json.dumps({**doc, "saturation": saturation}))
    return path, params, max(float(np.max(im)) for im in images)


def test_hdr_exr_values_above_one_are_data(tmp_path):
    path, params, brightest = _hdr_dataset(tmp_path)
    assert 30 < brightest < 60
    dataset = pf.load_dataset(path)
    assert dataset.saturation == [None] * 3
    result = pf.fit(dataset)
    assert result.pixels["saturated"] == 0
    mask = np.asarray(dataset.scene.gbuffer.mask)
    assert result.pixels["used"] == 3 * int(mask.sum())
    phong = pf.get_model("phong")
    np.testing.assert_allclose(phong.to_vector(result.params), phong.to_vector(params),
                               rtol=1e-6)


def test_a_scene_saturation_level_applies_to_float_images(tmp_path):
    path, _, brightest = _hdr_dataset(tmp_path, saturation=20.0)
    dataset = pf.load_dataset(path)
    assert dataset.saturation == [20.0] * 3
    result = pf.fit(dataset)
    over = sum(int(np.any(e.pixels >= 20, axis=-1)[np.asarray(dataset.scene.gbuffer.mask)]
                   .sum()) for e in dataset.images)
    assert over > 0 and result.pixels["saturated"] == over


def test_integer_images_saturate_at_their_maximum_code(tmp_path):
    sc = scene(size=12)
    image = np.asarray(pf.render(truth(), sc)) * 3  # clipped when stored
    pf.save_dataset(tmp_path / "d", sc, [image], files=["a.png"])
    dataset = pf.load_dataset(tmp_path / "d")
    assert dataset.saturation == [1.0]
    clipped = int(np.any(dataset.images[0].pixels >= 1, axis=-1).sum())
    result = pf.fit(dataset, known={"Ia": 0.3, "IL": [[0.7] * 3, None, None]})
    assert clipped > 0 and result.pixels["saturated"] == clipped


@pytest.mark.parametrize("value", [0, -1, "high", True])
def test_a_bad_saturation_level_is_refused(tmp_path, value):
    path, _, _ = _hdr_dataset(tmp_path, saturation=value)
    with pytest.raises(pf.InputError) as error:
        pf.load_dataset(path)
    assert error.value.field == "saturation"


def _stereo(params, model, sc):
    return [np.asarray(pf.render(params, sc, lights=[k], model=model)) for k in range(3)]


def test_relative_intensities_equal_the_absolute_fit_after_the_scale_gauge():
    """Phong, ratios known and the common scale free: the scale trades against rd and rs, so
    the gauge fixes it at 1; the fit is then the absolute fit with the scale moved into rd
    and rs (IL as given, rd and rs times the true scale)."""
    sc = scene(size=20)
    params, scale = truth(), np.array([2.0, 2.5, 3.0])
    ratios = np.asarray(params.IL) / scale
    images = _stereo(params, "phong", sc)
    lights = [[0], [1], [2]]
    absolute = pf.fit(sc, images, lights=lights,
                      known={"Ia": 0.3, "IL": np.asarray(params.IL).tolist()})
    relative = pf.fit(sc, images, lights=lights,
                      known={"Ia": 0.3, "IL": ratios.tolist(), "IL_scale": "free"})
    assert absolute.IL_scale is None
    np.testing.assert_allclose(relative.IL_scale, 1.0, rtol=1e-12)
    assert any(g.startswith("IL_scale.r = 1") for g in relative.identifiability.gauges)
    a, r = absolute.params, relative.params
    np.testing.assert_allclose(r.IL, ratios, rtol=1e-12)
    np.testing.assert_allclose(r.rd, np.asarray(a.rd) * scale, rtol=1e-7)
    np.testing.assert_allclose(r.rs, np.asarray(a.rs) * scale, rtol=1e-7)
    np.testing.assert_allclose([r.h, *r.ra], [a.h, *a.ra], rtol=1e-7)
    assert relative.rmse < 1e-10 and relative.identifiability.determined


@pytest.mark.slow  # about 27 s on 2 cores: two Strauss fits, each compiled for itself
def test_relative_intensities_free_the_bounded_strauss_colour():
    """Strauss with the ratios given at a fifth of the true intensities: as absolute values
    they pin the colour at c = 1; with the scale free the fit finds the scale and the
    colour."""
    sc = scene(size=20)
    params = pf.StraussParams([0.9, 0.6, 0.2], 0.8, 0.6, 0.0, 0.2,
                              [[1.0, 1.0, 1.0], [0.8, 0.9, 1.0], [0.6, 0.6, 0.5]])
    images = _stereo(params, "strauss", sc)
    given = (np.asarray(params.IL) / 5).tolist()
    lights = [[0], [1], [2]]
    pinned = pf.fit(sc, images, lights=lights, model="strauss", compare=False,
                    known={"Ia": 0.2, "IL": given})
    freed = pf.fit(sc, images, lights=lights, model="strauss", compare=False,
                   known={"Ia": 0.2, "IL": given, "IL_scale": "free"})
    assert pinned.rmse > 1e-3 and np.max(pinned.params.c) > 0.999
    spec = pf.get_model("strauss")
    np.testing.assert_allclose(spec.to_vector(freed.params), spec.to_vector(params),
                               rtol=1e-6)
    np.testing.assert_allclose(freed.IL_scale, 5.0, rtol=1e-6)


@pytest.mark.parametrize("name", ["strauss", "ggx"])
def test_a_noisy_fit_with_relative_intensities_ends_at_the_least_squares_optimum(name):
    """Noisy images, the ratios of the intensities known and their common scale fitted: at
    the fit's answer the squared residual, computed here from renders, does not change to
    first order as the scale moves (each channel's, every light with it), nor as the colour
    moves; a fit whose normal equations left the tied lights out of the scale's row
    stopped where the scale's slope was not 0."""
    case = next(c for c in MODEL_CASES if c[0] == name)
    spec, params = pf.get_model(name), case[1]
    sc = scene(size=20, light_kind="directional")
    lights = [[0], [1], [2], [0, 1, 2]]
    rng = np.random.default_rng(3)
    images = [np.asarray(pf.render(params, sc, lights=on, model=name))
              + 0.01 * rng.standard_normal((20, 20, 3)) for on in lights]
    ratios = np.asarray(params.IL, float).reshape(3, -1) * np.ones((1, 3)) / 2
    known = {**case[2], "IL": ratios.tolist(), "IL_scale": "free"}
    result = pf.fit(sc, images, model=name, lights=lights, known=known, compare=False,
                    saturation=None)
    mask = np.asarray(sc.gbuffer.mask)
    fitted = spec.to_vector(result.params)

    def loss(vector):
        at = spec.from_vector(vector, 3)
        return sum(float(np.sum((np.asarray(pf.render(at, sc, lights=on, model=name))
                                 - image)[mask] ** 2)) for on, image in zip(lights, images))

    base = loss(fitted)
    colour = spec.index({"strauss": "c", "ggx": "base_color"}[name], 3)
    for c in range(3):
        for where in (spec.index("IL", 3)[:, c], colour[c]):
            up, down = (fitted.at[where].multiply(1 + sign * 1e-5) for sign in (1, -1))
            # d loss / d log(value): 0 at an optimum inside the range (1e-10 of the loss
            # here; 1e-2 when the scale's row left the tied lights out)
            slope = (loss(up) - loss(down)) / 2e-5
            assert abs(slope) <= 1e-6 * base, (c, where, slope / base)


def test_a_tied_intensity_has_its_ratio_times_the_scale_error():
    sc = scene(size=20)
    params = pf.StraussParams([0.9, 0.6, 0.2], 0.8, 0.6, 0.0, 0.2,
                              [[1.0, 1.0, 1.0], [0.8, 0.9, 1.0], [0.6, 0.6, 0.5]])
    rng = np.random.default_rng(3)
    images = [im + rng.normal(0, 0.01, im.shape) for im in _stereo(params, "strauss", sc)]
    freed = pf.fit(sc, images, lights=[[0], [1], [2]], model="strauss", compare=False,
                   known={"Ia": 0.2, "IL": np.asarray(params.IL).tolist(),
                          "IL_scale": "free"})
    err = np.asarray(freed.stderr["IL"])
    assert np.all(err > 1e-4)
    np.testing.assert_allclose(err[1:] / err[0], np.asarray(params.IL)[1:], rtol=1e-9)


def test_relative_intensities_need_known_ratios():
    sc = scene(size=12)
    image = np.asarray(pf.render(truth(), sc))
    for known, field in (({"IL_scale": "free"}, "known.IL_scale"),
                         ({"IL": [1.0, 1.0, 1.0], "IL_scale": "maybe"}, "known.IL_scale")):
        with pytest.raises(pf.InputError) as error:
            pf.fit(sc, image, known=known)
        assert error.value.field == field


def test_a_dataset_without_version_2_keys_stays_version_1(tmp_path):
    base = scene(size=12)
    pf.save_dataset(tmp_path / "d", base, [np.asarray(pf.render(truth(), base))])
    assert json.loads((tmp_path / "d" / "scene.json").read_text())["format"] == 1


def _gold_pixels(path) -> int:
    image = pf.read_image(path, "linear")  # the figure's 8-bit codes / 255, undecoded
    gold = np.array([255, 215, 0]) / 255
    return int(np.all(np.abs(image - gold) < 0.02, axis=-1).sum())


@pytest.mark.slow  # heavy (about 15 s); the textured plot test below draws through the same path
def test_the_plot_marks_left_out_pixels_in_gold(tmp_path):
    """A PNG sphere overexposed enough to clip: the figure shows its saturated pixels in
    gold, and a dataset without clipped pixels has none."""
    from phongfit._cli import main

    sc = scene(size=24)
    for name, gain in (("clipped", 3.0), ("clean", 0.5)):
        images = [np.asarray(pf.render(truth(), sc, lights=[k])) * gain for k in range(3)]
        pf.save_dataset(tmp_path / name, sc, images, lights=[[0], [1], [2]],
                        known={"Ia": 0.3, "IL": [[0.7 * gain] * 3, None, None]})
        assert main(["fit", str(tmp_path / name), "--quiet", "--out",
                     str(tmp_path / f"{name}.json"), "--plot",
                     str(tmp_path / f"{name}.png")]) in (0, 1)
    assert _gold_pixels(tmp_path / "clipped.png") > 50
    assert _gold_pixels(tmp_path / "clean.png") == 0


def test_the_plot_of_a_textured_fit_draws_the_albedo(tmp_path):
    """--plot --texture: the fitted panel is rendered with the albedo map, so a checkerboard
    albedo leaves a residual near zero (the global mean rd would leave the pattern)."""
    from phongfit._cli import main

    sc = scene(size=24)
    rows, cols = np.indices((24, 24))
    albedo = np.where(((rows // 6 + cols // 6) % 2)[..., None] == 0, [0.7, 0.5, 0.3],
                      [0.2, 0.3, 0.5])
    images = [np.asarray(pf.render(truth(), sc, lights=[k], albedo=albedo)) for k in range(3)]
    pf.save_dataset(tmp_path / "d", sc, images, lights=[[0], [1], [2]], files=[
        f"{k}.npy" for k in range(3)], known={"Ia": 0.3, "IL": [[0.7] * 3, None, None]})
    from phongfit.io import _plot

    drawn = {}
    original = _plot.render

    def spy(params, scene, **kwargs):
        drawn.setdefault("albedo", kwargs.get("albedo"))
        return original(params, scene, **kwargs)

    _plot.render = spy
    try:
        assert main(["fit", str(tmp_path / "d"), "--texture", "--quiet", "--out",
                     str(tmp_path / "r.json"), "--plot", str(tmp_path / "f.png")]) == 0
    finally:
        _plot.render = original
    # Where the albedo is determined (lit by some light; its stderr map is -1 elsewhere).
    lit = pf.read_image(tmp_path / "r_albedo_stderr.exr")[..., 0] >= 0
    assert lit.sum() > 0.9 * np.asarray(sc.gbuffer.mask).sum()
    np.testing.assert_allclose(np.asarray(drawn["albedo"])[lit], albedo[lit], rtol=1e-6)
