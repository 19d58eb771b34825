"""Multi-view fits read each image at its own view's pixels only (the data grouped by view),
and give what reading every image at every view's pixels, with the other views' left out,
gives."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import MODEL_CASES, synth_scene

import phongfit as pf
from phongfit._data import flat_views
from phongfit.fitting._observe import model_data, pixel_count
from phongfit.fitting._views import view_data
from phongfit.models import NormalEquations, get_model

SIZES = (16, 20, 12)  # views of different sizes: the pixels of the smaller ones are padded
VIEWS = [0, 0, 1, 2, 2, 2]  # and different numbers of images per view
LIGHTS = [[0], [1, 2], [0], [0, 1, 2], [1], [2]]


@pytest.fixture(scope="module")
def views_scene():
    parts = [synth_scene(size=size, seed=1).phongfit_scene() for size in SIZES]
    return pf.Scene.from_views([(p.camera, p.gbuffer) for p in parts], parts[0].lights)


def _images(scene, name, params, noise=0.0):
    """Per image its view's `(h, w, 3)`, rendered at the view alone with its lights."""
    rng = np.random.default_rng(2)
    out = []
    for view, lights in zip(VIEWS, LIGHTS):
        own = scene.single_view(view)
        image = np.asarray(pf.render(params, own, model=name, lights=lights))
        out.append(np.where(np.isfinite(image), image, 0) + rng.normal(0, noise, image.shape))
    return out


def _both(scene, spec, images):
    """The data grouped by view, and the same values as every image at every view's pixels
    with the other views' masked out (the layout before grouping)."""
    values, free = spec.parse_known({"Ia": 0.3}, scene.num_lights)
    lights_on = np.zeros((len(VIEWS), scene.num_lights))
    for i, lights in enumerate(LIGHTS):
        lights_on[i, lights] = 1
    grouped = view_data(spec, scene, images, VIEWS, lights_on, values, free, None, None)
    stacked = [scene.lift(image, view) for image, view in zip(images, VIEWS)]
    seen = np.stack([np.isfinite(image[..., 0]) for image in stacked])
    flat = model_data(spec, scene, stacked, lights_on, values, free, seen, None)
    return grouped, flat


def test_a_view_s_images_are_held_at_that_view_s_pixels_only(views_scene):
    name, params, _ = MODEL_CASES[0]
    grouped, flat = _both(views_scene, get_model(name), _images(views_scene, name, params))
    data = grouped[0]
    masked = [int(np.asarray(views_scene.crop(views_scene.gbuffer.mask, v)).sum())
              for v in range(3)]
    # views x (most images of a view) x (most pixels of a view, padded) values per channel
    assert data.views and data.observed.shape == (3, 3, pixel_count(max(masked)), 3)
    assert data.lights_on.shape == (3, 3, views_scene.num_lights)
    assert flat[0].observed.shape[:2] == (6, pixel_count(sum(masked)))
    # the same values are used, and counted, in both
    assert grouped[2] == {**flat[2], "masked_out": 0} and grouped[3] == flat[3]
    assert float(jnp.sum(data.weight)) == float(jnp.sum(flat[0].weight))


@pytest.mark.parametrize("case", [c for c in MODEL_CASES if c[0] in ("phong", "strauss",
                                                                        "ggx")],
                         ids=lambda c: c[0])
def test_the_grouped_normal_equations_are_the_flat_ones(views_scene, case):
    """The Phong family's sufficient statistics, Strauss's and GGX's default blocks: the
    sums over views are the sums over every image and pixel."""
    name, params, _ = case
    spec = get_model(name)
    (grouped, start, *_), (flat, *_) = _both(views_scene, spec,
                                             _images(views_scene, name, params, noise=0.01))
    phi = spec.to_vector(params) * 1.05  # off the truth: a residual in every image
    normal_fn = NormalEquations(spec)
    for a, b in zip(normal_fn(phi, grouped), normal_fn(phi, flat)):
        a, b = np.asarray(a), np.asarray(b)
        assert np.max(np.abs(a - b)) <= 1e-10 * np.max(np.abs(b)), name
    # The start's subsample (here every pixel: few) is grouped by view too; as one pixel
    # list (what a model's start reads) it holds every image at its own view's pixels.
    assert start.views and float(jnp.sum(start.weight)) == float(jnp.sum(flat.weight))
    joined = flat_views(start)
    assert not joined.views and joined.observed.shape[0] == 3 * 3  # views x most images
    for a, b in zip(normal_fn(phi, joined), normal_fn(phi, start)):
        a, b = np.asarray(a), np.asarray(b)
        assert np.max(np.abs(a - b)) <= 1e-10 * np.max(np.abs(b)), name


def test_the_coarse_subsample_is_every_kth_pixel_of_each_view(views_scene):
    """The starts' race reads every k-th pixel of each view's own pixels (the least k that
    leaves at most the given pixel-images), its terms beside its values: its normal
    equations are the sum over the views of each view's rows 0, k, 2k, ... taken apart."""
    from phongfit._data import per_view
    from phongfit.fitting._observe import _take_rows
    from phongfit.fitting._starts import coarse, values

    spec = get_model("ggx")
    params = pf.GGXParams([0.8, 0.5, 0.3], 0.3, 0.4, [0.2, 0.15, 0.1], [0.3] * 3,
                          [[0.6, 0.5, 0.4]] * 3)
    (grouped, *_), (flat, *_) = _both(views_scene, spec,
                                      _images(views_scene, "ggx", params, noise=0.01))
    phi = spec.to_vector(params) * 1.05
    normal_fn = NormalEquations(spec)
    for data in (grouped, flat):
        pixels = data.observed.shape[-2]
        most = values(data) // pixels * -(-pixels // 3)  # images x a third of the pixels
        thin = coarse(data, most)
        assert thin.observed.shape[-2] == -(-pixels // 3) and values(thin) == most
        assert values(coarse(data, most - 1)) < most and coarse(data, values(data)) is data
        rows = jnp.arange(0, pixels, 3)

        def taken(view):
            return normal_fn(phi, _take_rows(view, rows, jnp.ones(rows.shape, bool)))

        parts = per_view(taken, data)
        expected = [np.sum(a, axis=0) for a in parts] if data.views else parts
        for a, b in zip(normal_fn(phi, thin), expected):
            a, b = np.asarray(a), np.asarray(b)
            assert np.max(np.abs(a - b)) <= 1e-10 * np.max(np.abs(b)), data.views
        # With the model's highlight: its brightest quarter of the pixels kept, and every
        # k-th of the rest, each pixel once.
        lit = coarse(data, most, spec.highlight)
        top = -(-pixels // 3) // 4
        stride = -(-pixels // (-(-pixels // 3) - top))

        def brightest(view):
            weight, score = (np.asarray(a) for a in spec.highlight(view.terms))
            seen = np.any(np.asarray(view.weight) > 0, axis=(0, 2))
            base = np.where(seen, np.max(np.where(weight > 0, score, -np.inf), axis=1),
                            -np.inf)
            chosen = np.union1d(np.argsort(-base, kind="stable")[:top],
                                np.arange(0, pixels, stride))
            return normal_fn(phi, _take_rows(view, jnp.asarray(chosen),
                                             jnp.ones(chosen.size, bool)))

        parts = per_view(brightest, data) if not data.views else [
            np.sum(a, axis=0) for a in _each_view(brightest, data)]
        for a, b in zip(normal_fn(phi, lit), parts):
            a, b = np.asarray(a), np.asarray(b)
            assert np.max(np.abs(a - b)) <= 1e-10 * np.max(np.abs(b)), data.views


def _each_view(fn, data):
    """`fn` of each view's data (ungrouped) on the host, stacked: as `per_view`, untraced."""
    import dataclasses

    import equinox as eqx

    arrays, static = eqx.partition(data.terms, eqx.is_array)
    out = []
    for v in range(data.observed.shape[0]):
        terms = eqx.combine(jax.tree_util.tree_map(lambda a: a[v], arrays), static)
        out.append(fn(dataclasses.replace(
            data, terms=terms, observed=data.observed[v], weight=data.weight[v],
            lights_on=data.lights_on[v], slots=data.slots[v],
            slot_weight=data.slot_weight[v], views=False)))
    return [np.stack([np.asarray(o[i]) for o in out]) for i in range(len(out[0]))]


def test_a_multi_view_fit_by_views_is_the_fit_by_masks(views_scene):
    name, params, known = MODEL_CASES[0]
    images = _images(views_scene, name, params, noise=0.003)
    by_views = pf.fit(views_scene, images, lights=LIGHTS, views=VIEWS, known=known,
                      saturation=None)
    stacked = [views_scene.lift(image, view) for image, view in zip(images, VIEWS)]
    seen = np.stack([np.isfinite(image[..., 0]) for image in stacked])
    by_masks = pf.fit(views_scene, stacked, lights=LIGHTS, mask=seen, known=known,
                      saturation=None)
    spec = get_model(name)
    a, b = (np.asarray(spec.to_vector(r.params)) for r in (by_views, by_masks))
    # The same optimum, to what float64 defines it by: a loss of N values with noise rises
    # by d^2 / N of itself where a parameter moves d standard errors, so a loss resolved to
    # a few eps leaves each parameter free by about sqrt(N eps) standard errors (the fits
    # differ by 3.9e-7 of them here, h by 2.1e-9 of itself: 26 and 6 steps, in a fresh
    # environment on 2026-12-24).
    variance = np.diag(by_masks.covariance)
    fitted = np.isfinite(variance) & (variance > 0)  # the known entries are the same values
    resolved = 4 * np.sqrt(by_masks.pixels["values_used"] * np.finfo(float).eps)
    assert by_views.converged and np.array_equal(a[~fitted], b[~fitted])
    assert np.max(np.abs(a - b)[fitted] / np.sqrt(variance[fitted])) < resolved
    assert by_views.rmse == pytest.approx(by_masks.rmse, rel=1e-12)
    assert np.allclose(by_views.covariance, by_masks.covariance, rtol=1e-6, atol=0)
    assert by_views.pixels["values_used"] == by_masks.pixels["values_used"]
    # donated, the terms are made from the masked rows of the G-buffer and the viewers
    other = pf.Scene.from_views([(views_scene.single_view(v).camera,
                                  views_scene.single_view(v).gbuffer) for v in range(3)],
                                views_scene.lights)
    donated = pf.fit(other, list(stacked), lights=LIGHTS, mask=seen, known=known,
                     saturation=None, donate=True)
    assert other.gbuffer.normal.is_deleted()
    np.testing.assert_array_equal(donated.covariance, by_masks.covariance)
    # the stacked frame's images are cropped to their views: the same fit
    again = pf.fit(views_scene, stacked, lights=LIGHTS, views=VIEWS, known=known,
                   saturation=None)
    assert np.array_equal(spec.to_vector(again.params), spec.to_vector(by_views.params))


def test_the_bound_by_views_is_the_bound_by_masks(views_scene):
    name, params, known = MODEL_CASES[0]
    stacked = [views_scene.lift(image, view)
               for image, view in zip(_images(views_scene, name, params), VIEWS)]
    seen = np.stack([np.isfinite(image[..., 0]) for image in stacked])
    by_views = pf.cramer_rao_bound(views_scene, params, sigma=0.01, lights=LIGHTS,
                                   known=known, views=VIEWS)
    by_masks = pf.cramer_rao_bound(views_scene, params, sigma=0.01, lights=LIGHTS,
                                   known=known, mask=seen)
    assert np.max(np.abs(by_views - by_masks)) <= 1e-9 * np.max(np.abs(by_masks))
    with pytest.raises(pf.InputError) as error:
        pf.cramer_rao_bound(views_scene, params, sigma=0.01, lights=LIGHTS, views=[0, 5])
    assert error.value.field == "views"


@pytest.mark.parametrize("views, field, words", [
    ([0, 0, 1], "views", "one view index from 0 to 2 per image (6)"),
    ([0, 0, 1, 2, 2, 3], "views", "from 0 to 2"),
    ([0, 0, 1, 2, 2, True], "views", "from 0 to 2"),
    ([0, 1, 1, 2, 2, 2], "images[1]", "its view (1) is 20x20"),
])
def test_bad_views_are_refused_naming_the_field(views_scene, views, field, words):
    name, params, known = MODEL_CASES[0]
    images = _images(views_scene, name, params)
    with pytest.raises(pf.InputError) as error:
        pf.fit(views_scene, images, lights=LIGHTS, views=views, known=known)
    assert error.value.field == field and words in error.value.message


def test_views_are_refused_for_one_view_and_for_a_dataset(views_scene, tmp_path):
    name, params, known = MODEL_CASES[0]
    one = synth_scene(size=16, seed=1).phongfit_scene()
    image = np.asarray(pf.render(params, one, lights=[0]))
    with pytest.raises(pf.InputError) as error:
        pf.fit(one, [image], lights=[[0]], views=[0], known=known)
    assert error.value.field == "views" and "one view" in error.value.message
    with pytest.raises(pf.InputError) as error:
        pf.fit(views_scene, _images(views_scene, name, params), lights=LIGHTS, known=known)
    assert error.value.field == "scene" and "give views" in error.value.message


def test_a_multi_view_comparison_reads_a_column_per_view_and_an_even_sample_of_it(
        views_scene, monkeypatch):
    """The simpler fit of a multi-view fit reads its own copy of each view's masked pixels
    (one column per view): the same fit as Phong's of the inputs themselves; beyond
    `SIMPLER_VALUES` pixel-images (each image's own view's), every stride-th of each view's
    pixels, where a fit's residual is measured (checked against a render)."""
    from phongfit.fitting import _simpler
    from phongfit.fitting._observe import lights_per_image

    name, params, known = MODEL_CASES[0]
    images = _images(views_scene, name, params, noise=0.003)
    arguments = dict(scene=views_scene, images=images, lights=LIGHTS, known=known, mask=None,
                     views=VIEWS, saturation=None, max_steps=256)
    masked = [int(np.asarray(views_scene.crop(views_scene.gbuffer.mask, v)).sum())
              for v in range(3)]
    comparison = _simpler.comparison_inputs(views_scene, images, None, arguments)
    assert comparison.arguments["scene"].views == (
        (0, masked[0], 1), (masked[0], masked[1], 1), (sum(masked[:2]), masked[2], 1))
    simpler = _simpler.simpler_fit(get_model("strauss"), dict(comparison.arguments))
    phong = pf.fit(views_scene, images, lights=LIGHTS, views=VIEWS, known=known,
                   saturation=None)
    a, b = (np.asarray(get_model(name).to_vector(r.params)) for r in (simpler, phong))
    assert not comparison.sampled and np.max(np.abs(a - b) / np.abs(b)) < 1e-9

    limit = 600
    monkeypatch.setattr(_simpler, "SIMPLER_VALUES", limit)
    comparison = _simpler.comparison_inputs(views_scene, images, None, arguments)
    stride = -(-sum(masked[v] for v in VIEWS) // limit)
    assert stride > 1 and comparison.rows == sum(-(-m // stride) for m in masked)
    assert comparison.pixels == sum(masked)
    spec = get_model(name)
    values, free = spec.parse_known(known, views_scene.num_lights)
    rmse = _simpler.sample_rmse(spec, np.asarray(spec.to_vector(phong.params)), comparison,
                                lights_per_image(LIGHTS, len(VIEWS), views_scene.num_lights),
                                values, free, spec.ties(known, views_scene.num_lights))
    residuals = []
    for image, view, lights in zip(images, VIEWS, LIGHTS):
        own = views_scene.single_view(view)
        rows = np.flatnonzero(np.asarray(own.gbuffer.mask))[::stride]
        rendered = np.asarray(pf.render(phong.params, own, lights=lights))
        residuals.append((rendered - image).reshape(-1, 3)[rows])
    np.testing.assert_allclose(rmse, np.sqrt(np.mean(np.concatenate(residuals) ** 2)),
                               rtol=1e-9)
    assert rmse != phong.rmse
