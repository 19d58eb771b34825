"""Starts from the images of a few lights (`phongfit.fitting._starts.start_lights`,
`starts_of`): which images are chosen, and that the starts are the model's starts on those
images' data, with the intensities of every light the best ones for each start's material."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import scene

import phongfit as pf
from phongfit._project import projection
from phongfit.fitting import _observe, _starts
from phongfit.models import NormalEquations

GGX = pf.get_model("ggx")


def _one_each(count):
    return np.eye(count)


def _free(model, known, num_lights):
    return model.parse_known(known, num_lights)[1]


NO_TIES = (np.full(1, -1), None)
KNOWN = {"Ia": 0.3, "IL": [[0.7, 0.7, 0.7]] + [None] * 39}


def test_the_images_of_known_lights_come_first_then_images_spread_over_the_list():
    images, lights = _starts.start_lights(GGX, _one_each(40), _free(GGX, KNOWN, 40),
                                          NO_TIES, None)
    assert len(lights) == _starts.START_LIGHTS == len(images)
    assert images[0] == 0 and 39 in images and 19 in images  # known, the ends, the middle
    assert np.all(np.diff(images) <= 40 // 8)  # no gap wider than twice the even one
    # 3 lights in each image, the known one (light 5) in image 5's set only
    on = np.zeros((40, 40))
    for i in range(40):
        on[i, [i, (i + 1) % 40, (i + 2) % 40]] = 1
    known = {"IL": {5: [0.7, 0.7, 0.7]}}
    images, lights = _starts.start_lights(GGX, on, _free(GGX, known, 40), NO_TIES, None)
    assert set(images) >= {3, 4, 5} and set(lights) >= {3, 4, 5, 6, 7}
    assert set(lights) == set(np.flatnonzero(on[list(images)].any(axis=0)))
    assert len(lights) <= _starts.START_LIGHTS


def test_every_image_makes_the_starts_where_the_race_does_not_project_or_few_lights_are_on():
    on, free = _one_each(40), _free(GGX, KNOWN, 40)
    phong = pf.get_model("phong")
    assert _starts.start_lights(phong, on, _free(phong, KNOWN, 40), NO_TIES, None) is None
    assert _starts.start_lights(GGX, on, free, NO_TIES, [0] * 40) is None  # views
    tied = GGX.ties({"IL": [0.7] * 40, "IL_scale": "free"}, 40)
    assert _starts.start_lights(GGX, on, _free(GGX, {"IL": [0.7] * 40, "IL_scale": "free"},
                                                    40), tied, None) is None
    all_known = _free(GGX, {"Ia": 0.3, "IL": [0.7] * 40}, 40)
    assert _starts.start_lights(GGX, on, all_known, NO_TIES, None) is None
    few = np.zeros((40, 40))
    few[:, :_starts.START_LIGHTS] = _one_each(40)[:, :_starts.START_LIGHTS]
    assert _starts.start_lights(GGX, few, free, NO_TIES, None) is None


def _data(sc, images, lights_on, known, num_lights):
    values, free = GGX.parse_known(known, num_lights)
    return _observe.model_data(GGX, sc, images, lights_on, values, free, None, None)[0]


def _twelve(seed, base_color, roughness, metallic):
    """`(scene, truth, images, known)`: 12 images of one directional light each on a 16²
    sphere, GGX with random intensities and noise 1e-3, Ia and IL[0] known."""
    sc = scene(size=16, num_lights=12, light_kind="directional")
    rng = np.random.default_rng(seed)
    truth = pf.GGXParams(base_color, roughness, metallic, [0.2, 0.15, 0.1], [0.3] * 3,
                         rng.uniform(0.3, 0.8, (12, 3)))
    images = [np.asarray(pf.render(truth, sc, lights=[k])) + 1e-3 * rng.standard_normal(
        (16, 16, 3)) for k in range(12)]
    known = {"Ia": 0.3, "IL": [np.asarray(truth.IL[0]).tolist()] + [None] * 11}
    return sc, truth, images, known


def test_the_starts_are_those_of_the_chosen_images_with_the_best_intensities(monkeypatch):
    """GGX, 12 images of one directional light each on a 16² sphere (every pixel in the
    start's subsample), starts from 4 lights: each start's material is what the model's
    starts give on the data of those 4 images and lights alone (made here from a scene of
    those lights), and its intensities are the best ones for it over all 12 images."""
    monkeypatch.setattr(_starts, "START_LIGHTS", 4)
    count = 12
    sc, truth, images, known = _twelve(0, [0.8, 0.5, 0.3], 0.3, 0.4)
    data = _data(sc, images, _one_each(count), known, count)
    images_used, lights = _starts.start_lights(GGX, _one_each(count),
                                               _free(GGX, known, count), NO_TIES, None)
    assert images_used == lights == (0, 2, 5, 11)  # the known light, the ends, the middle, ...
    project = projection(GGX, data, NormalEquations(GGX))
    starts = eqx.filter_jit(_starts.starts_of)(GGX, data, (images_used, lights), project)

    few_scene = pf.Scene(sc.camera, tuple(sc.lights[k] for k in lights), sc.gbuffer)
    few_known = {"Ia": 0.3, "IL": [known["IL"][k] for k in lights]}
    few = _data(few_scene, [images[i] for i in images_used], _one_each(len(lights)),
                few_known, len(lights))
    # The terms of a scene of 4 lights differ from those of 12 cut to 4 in the last bit (the
    # lights' half vectors, computed together), and the ambient of these starts is ill
    # conditioned enough to turn that into 1e-4: the cut terms are checked to rounding, and
    # the starts are compared on them.
    cut = GGX.light_terms(data.terms, jnp.asarray(lights))
    for mine, theirs in zip(*(jax.tree_util.tree_leaves(t) for t in (cut, few.terms))):
        np.testing.assert_allclose(np.asarray(mine, float), np.asarray(theirs, float),
                                   rtol=0, atol=4 * np.finfo(float).eps)
    few = eqx.tree_at(lambda d: d.terms, few, cut)
    alone = eqx.filter_jit(lambda d: GGX.starts(d))(few)
    assert starts.shape == (alone.shape[0], GGX.size(count))
    material = ~np.isin(np.arange(GGX.size(count)),
                        np.concatenate([GGX.index("Ia", count), GGX.index("IL", count).ravel()]))
    few_material = ~np.isin(np.arange(GGX.size(len(lights))), np.concatenate(
        [GGX.index("Ia", len(lights)), GGX.index("IL", len(lights)).ravel()]))
    np.testing.assert_allclose(np.asarray(starts)[:, material],
                               np.asarray(alone)[:, few_material], rtol=1e-12, atol=1e-14)
    best = eqx.filter_jit(lambda s: project.best(s, data)[0])
    for start in starts:
        np.testing.assert_allclose(np.asarray(best(start)), np.asarray(start), rtol=1e-10,
                                   atol=1e-12)
    il = GGX.index("IL", count)
    assert np.all(np.asarray(starts)[:, il[1:]] >= 0)
    np.testing.assert_array_equal(np.asarray(starts)[:, il[0]],
                                  np.broadcast_to(truth.IL[0], (starts.shape[0], 3)))


@pytest.mark.slow  # about 50 s on 2 cores: two GGX fits, each compiled for itself
def test_a_fit_from_the_few_lights_starts_ends_where_one_from_every_light_does(monkeypatch):
    """The same noisy 12-image GGX fit with its starts from 4 lights and from all 12 (the
    optimum is the data's, not the start's; the fit's `start` is the race's winner after
    its refinement, the same both ways here)."""
    name = "ggx"
    count = 12
    sc, _, images, known = _twelve(1, [0.7, 0.5, 0.4], 0.25, 0.2)
    out = {}
    free = _free(pf.get_model(name), known, count)
    for limit in (4, count):
        monkeypatch.setattr(_starts, "START_LIGHTS", limit)
        few = _starts.start_lights(pf.get_model(name), _one_each(count), free, NO_TIES, None)
        assert (few is None) == (limit == count)
        out[limit] = pf.fit(sc, images, model=name, lights=[[k] for k in range(count)],
                            known=known, compare=False, saturation=None)
    assert out[4].ok and out[count].ok
    assert out[4].rmse == pytest.approx(out[count].rmse, rel=1e-10)
    spec = pf.get_model(name)
    np.testing.assert_allclose(spec.to_vector(out[4].params),
                               spec.to_vector(out[count].params), rtol=1e-6, atol=1e-9)
