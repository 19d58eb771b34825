"""Host memory while a fit's data is built: each large array is made once and let go as soon
as it is not needed (at 4096² in float64 each pixel-sized array is 70-400 MB, so a second
copy of any of them is what decides whether a fit fits the machine). NumPy reports its
allocations to `tracemalloc`, which measures the peak of each step here."""

import dataclasses
import gc
import tracemalloc
import weakref

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import phongfit as pf
from phongfit._params import to_device
from phongfit.fitting._observe import observations, start_rows
from tests.helpers import known_for, scene, truth


def _peak(fn, *args):
    """`(fn(*args), the peak of NumPy's memory while it ran, beyond what it started with)`."""
    gc.collect()
    tracemalloc.start()
    try:
        tracemalloc.reset_peak()
        before = tracemalloc.get_traced_memory()[0]
        out = fn(*args)
        return out, tracemalloc.get_traced_memory()[1] - before
    finally:
        tracemalloc.stop()


def test_observations_hold_one_copy_of_the_observed_values():
    """`np.take(..., out=)` with numpy's default mode="raise" fills a buffer as large as `out`
    and copies it over: the peak was twice the observed values."""
    rng = np.random.default_rng(0)
    image = rng.uniform(0, 0.9, (300, 400, 3))
    index = np.flatnonzero(rng.random(300 * 400) < 0.8)
    (observed, weight, _), peak = _peak(observations, [image], index,
                                        np.ones(index.size, bool), None, 1.0)
    np.testing.assert_array_equal(observed[0], image.reshape(-1, 3)[index])
    assert weight.all()
    # The observed values, and bool masks of the pixels (a byte per value at most, each).
    assert peak < 1.5 * observed.nbytes, peak / observed.nbytes


def test_the_start_subsample_makes_each_pixel_sized_array_once():
    """Against the rows of every used pixel, their negated scores, the partition and the
    list of the rest, all at once (some 5 arrays of 8 bytes a pixel): now the scores and
    their partition, then the used pixels' indices."""
    rng = np.random.default_rng(1)
    used = rng.random(400_000) < 0.9
    base = np.where(rng.random(used.size) < 0.3, rng.uniform(-2, 0, used.size), -np.inf)
    count = int(used.sum())
    (take, valid), peak = _peak(start_rows, used, base, 1)
    assert peak < 2.5 * 8 * count, peak / (8 * count)
    # What it keeps: the most highlighted pixels among the used ones, and an even sample.
    kept = take[valid]
    assert np.all(used[kept]) and np.all(np.diff(kept) > 0)
    top = np.flatnonzero(used)[np.argsort(-base[used], kind="stable")[:1000]]
    assert set(top.tolist()) <= set(kept.tolist())


def test_start_rows_chooses_as_the_set_difference_did():
    """The rest of the pixels, every stride-th, found without listing them: the same rows as
    listing them by `np.setdiff1d` (the code before), ties among the scores included."""
    from phongfit._geometry import padded_size
    from phongfit.fitting._observe import START_HIGHLIGHT_PIXELS, START_PIXELS, START_VALUES

    def listed(used, base, images):
        rows = np.flatnonzero(used)
        share = min(1.0, START_VALUES / (START_PIXELS * images))
        pixels, highlight = int(START_PIXELS * share), int(START_HIGHLIGHT_PIXELS * share)
        base = np.full(used.size, -np.inf) if base is None else base
        top = np.argpartition(-base[rows], highlight)[:highlight]
        rest = np.setdiff1d(np.arange(rows.size), top, assume_unique=True)
        chosen = np.sort(rows[np.concatenate([top, rest[:: -(-rest.size // (pixels -
                                                                            highlight))]])])
        take = np.zeros(padded_size(chosen.size), np.int32)
        take[: chosen.size] = chosen
        return take, np.arange(take.size) < chosen.size

    rng = np.random.default_rng(2)
    for size, images in ((12_000, 1), (50_000, 3), (200_000, 8), (200_000, 96)):
        used = rng.random(size) < 0.8
        for base in (None, rng.random(size), np.round(rng.random(size), 2),
                     np.where(rng.random(size) < 0.99, -np.inf, rng.random(size))):
            for got, want in zip(start_rows(used, base, images), listed(used, base, images)):
                np.testing.assert_array_equal(got, want)


def _placed(count: int, offset: int) -> np.ndarray:
    """`count` random float64 values starting `offset` bytes past a 64-byte boundary: on the
    CPU, device_put shares the memory of an aligned array (offset 0) and copies any other."""
    raw = np.empty(count * 8 + 128, np.uint8)
    start = -raw.ctypes.data % 64 + offset
    array = raw[start:start + count * 8].view(np.float64)
    array[...] = np.random.default_rng(offset).random(count)
    return array


def test_a_callers_array_changed_after_the_transfer_leaves_the_device_array_as_it_was():
    """device_put shared a 64-byte-aligned host array's memory (jax-ml/jax#37830), so a caller
    changing its array afterwards changed the "immutable" JAX array (a G-buffer's mask, a
    parameter vector), by chance of where the allocator put it; the device array is a copy
    whatever the alignment."""
    for count in (1000, 1 << 21):
        for offset in (0, 8, 16):
            array = _placed(count, offset)
            moved = to_device(array)
            was = np.asarray(moved).copy()
            assert moved.unsafe_buffer_pointer() != array.ctypes.data
            array[:] = -1.0
            np.testing.assert_array_equal(np.asarray(moved), was)
    sc = scene(size=24)
    mask = np.asarray(sc.gbuffer.mask)
    raw = np.empty(mask.size + 64, bool)
    placed = raw[-raw.ctypes.data % 64:][:mask.size].reshape(mask.shape)
    placed[...] = mask
    gbuffer = pf.GBuffer(np.asarray(sc.gbuffer.position), np.asarray(sc.gbuffer.normal), placed)
    placed[...] = True
    np.testing.assert_array_equal(np.asarray(gbuffer.mask), mask)


def test_a_large_host_array_moved_to_the_device_is_let_go_with_its_owner():
    """The host array, on or off a 64-byte boundary, is let go with its last owner: never held
    twice. The transfer held a copied array through a reference cycle until the next garbage
    collection, and a shared (aligned) one until a full one, after the device array had gone;
    with the collector off, a cycle would hold it for ever. (The runtime may drop its own
    reference on a thread of its own, which needs the interpreter's lock: so it looks for a
    second.)"""
    import time

    for offset in (0, 8, 16):
        array = _placed(1 << 21, offset)  # 16 MiB of float64
        alive = weakref.ref(array.base)  # the memory's owner
        was = gc.isenabled()
        gc.disable()
        try:
            moved = to_device(array)
            del array
            deadline = time.monotonic() + 1.0
            while alive() is not None and time.monotonic() < deadline:
                time.sleep(0.001)  # lets the runtime's thread take the interpreter's lock
            assert alive() is None, offset
        finally:
            if was:
                gc.enable()
        assert moved.shape == (1 << 21,)


def test_no_host_copy_of_an_array_outlives_its_device_array():
    """Once the device array has gone, no host copy of it is left: a copy that device_put
    shared (an aligned one) was held by a reference cycle until a full garbage collection,
    beside the next fit's arrays. NumPy's allocations are traced from after the source was
    made, so what is left is what the transfer made."""
    import time

    for offset in (0, 8):
        array = _placed(1 << 21, offset)  # 16 MiB of float64
        was = gc.isenabled()
        gc.disable()
        tracemalloc.start()
        try:
            moved = to_device(array)
            del moved
            deadline = time.monotonic() + 1.0
            while tracemalloc.get_traced_memory()[0] > 1 << 20 and time.monotonic() < deadline:
                time.sleep(0.001)
            assert tracemalloc.get_traced_memory()[0] < 1 << 20, offset
        finally:
            tracemalloc.stop()
            if was:
                gc.enable()


@pytest.mark.parametrize("model, field", [("phong", "spec_weight"), ("ggx", "visibility"),
                                          ("strauss", "spec_weight")])
def test_unattenuated_terms_hold_their_light_weight_as_bool(model, field):
    """With no visibility map and no falloff a light's weight in the terms is 0 or 1: held
    as bool (an eighth of float64's bytes; at 4096² with 3 lights, 277 MB less), it shades
    exactly as the same weights in float do; with falloff or a visibility map it is float."""
    spec = pf.get_model(model)
    params = {"phong": truth(),
              "ggx": pf.GGXParams([0.8, 0.5, 0.3], 0.3, 0.4, [0.2, 0.2, 0.2], 0.3,
                                  [[0.9, 0.8, 0.7], [0.5, 0.6, 0.7], [0.4, 0.4, 0.4]]),
              "strauss": pf.StraussParams([0.8, 0.5, 0.3], 0.6, 0.3, 0.0, 0.3,
                                          [[0.9, 0.8, 0.7], [0.5, 0.6, 0.7], [0.4, 0.4, 0.4]]),
              }[model]
    sc = scene(size=24)
    index = np.flatnonzero(np.asarray(sc.gbuffer.mask))
    valid = np.ones(index.size, bool)
    terms = spec.terms(sc, index, valid)
    assert getattr(terms, field).dtype == bool
    as_float = dataclasses.replace(terms, **{field: getattr(terms, field).astype(np.float64)})
    lights_on = np.eye(3)
    np.testing.assert_array_equal(np.asarray(spec.shade(params, terms, lights_on)),
                                  np.asarray(spec.shade(params, as_float, lights_on)))
    falling = pf.Scene(sc.camera, [pf.PointLight(np.asarray(light.position), "inverse-square")
                                   for light in sc.lights], sc.gbuffer)
    assert getattr(spec.terms(falling, index, valid), field).dtype == np.float64
    g = sc.gbuffer
    shaded = pf.Scene(sc.camera, sc.lights, pf.GBuffer(
        np.asarray(g.position), np.asarray(g.normal), np.asarray(g.mask),
        np.full((*g.shape, 3), 0.5)))
    assert getattr(spec.terms(shaded, index, valid), field).dtype == np.float64


def test_terms_that_follow_from_others_are_derived_not_held():
    """GGX holds no V.H (it is (N.L + N.V) / (2 N.H) where lit: checked against V.H from
    the G-buffer's vectors), and Strauss no angle of incidence where the visibility is 1
    everywhere (it is the angle of the clamped N.L: the same values as the one held with a
    visibility map of ones, and the same shading): at 4096² with 3 lights in float64, 320 MB
    less each."""
    sc = scene(size=24)
    index = np.flatnonzero(np.asarray(sc.gbuffer.mask))
    valid = np.ones(index.size, bool)
    ggx = pf.get_model("ggx").terms(sc, index, valid)
    assert "v_dot_h" not in {f.name for f in dataclasses.fields(ggx)}
    g = sc.gbuffer
    position = np.asarray(g.position).reshape(-1, 3)[index]
    view = np.asarray(sc.camera.eye) - position
    view /= np.linalg.norm(view, axis=-1, keepdims=True)
    light = np.stack([np.asarray(lt.position) - position for lt in sc.lights], axis=1)
    light /= np.linalg.norm(light, axis=-1, keepdims=True)
    half = light + view[:, None]
    half /= np.linalg.norm(half, axis=-1, keepdims=True)
    lit = np.asarray(ggx.lit)
    assert lit.mean() > 0.3
    np.testing.assert_allclose(np.asarray(ggx.v_dot_h)[lit],
                               np.einsum("pkc,pc->pk", half, view)[lit], rtol=0, atol=1e-14)
    assert np.all(np.asarray(ggx.v_dot_h)[~lit] == 0)
    spec = pf.get_model("strauss")
    unit = spec.terms(sc, index, valid)
    # The same G-buffer arrays (GBuffer() normalises its normals again) with a map of ones
    ones = eqx.tree_at(lambda s: s.gbuffer.visibility, sc, jnp.ones((*g.shape, 3)),
                       is_leaf=lambda x: x is None)
    held = spec.terms(ones, index, valid)
    assert unit.held_incidence is None and held.held_incidence is not None
    np.testing.assert_array_equal(np.asarray(unit.incidence), np.asarray(held.incidence))
    params = pf.StraussParams([0.8, 0.5, 0.3], 0.6, 0.3, 0.0, 0.3,
                              [[0.9, 0.8, 0.7], [0.5, 0.6, 0.7], [0.4, 0.4, 0.4]])
    np.testing.assert_array_equal(np.asarray(spec.shade(params, unit, np.eye(3))),
                                  np.asarray(spec.shade(params, held, np.eye(3))))


def test_a_float64_npy_image_is_read_into_one_array(tmp_path):
    """Copied out of a memory map (whose pages the process also held) and then copied again
    by a float64 conversion: now read straight into the array it returns."""
    image = np.random.default_rng(3).random((200, 300, 3))
    np.save(tmp_path / "i.npy", image)
    read, peak = _peak(pf.read_image, tmp_path / "i.npy")
    np.testing.assert_array_equal(read, image)
    assert peak < 1.2 * image.nbytes, peak / image.nbytes


def _stereo(tmp_path):
    import data_synth as ds

    return ds.write_dataset(tmp_path / "stereo", size=24, num_lights=3, capture="stereo",
                            noise=0.01, seed=4, file_format="npy")


def test_a_donated_fit_lets_go_of_each_input_once_read_and_fits_the_same(tmp_path,
                                                                        monkeypatch):
    """`donate=True`: the images are gone (no reference left) before the terms are made,
    and so are the G-buffer's full frames (the terms are made from its masked pixels'
    rows); the fit is the same, to the last bit, as the one that keeps them."""
    from phongfit.fitting import _observe

    path = _stereo(tmp_path)
    kept = pf.fit(pf.load_dataset(path))
    dataset = pf.load_dataset(path)
    # The arrays that own the images' memory (each entry's pixels may be a view of one).
    images = [weakref.ref(entry.pixels if entry.pixels.base is None else entry.pixels.base)
              for entry in dataset.images]
    gbuffer = dataset.scene.gbuffer
    seen = []
    terms = _observe._terms

    def terms_after_the_images(*args):
        gc.collect()
        seen.append(("images", [alive() is None for alive in images]))
        seen.append(("gbuffer", [gbuffer.position.is_deleted(),
                                 gbuffer.normal.is_deleted()]))
        return terms(*args)

    monkeypatch.setattr(_observe, "_terms", terms_after_the_images)
    donated = pf.fit(dataset, donate=True)
    assert seen == [("images", [True] * 3), ("gbuffer", [True, True])]
    assert all(entry.pixels is None for entry in dataset.images)
    assert np.asarray(gbuffer.mask).any()  # the mask, which says the shape, is kept
    np.testing.assert_array_equal(donated.covariance, kept.covariance)
    for field, value in kept.params.to_dict().items():
        np.testing.assert_array_equal(donated.params.to_dict()[field], value)
    assert donated.steps == kept.steps and donated.rmse == kept.rmse


@pytest.mark.parametrize("model", ["phong", "ggx"])
def test_a_donated_gbuffers_data_made_from_its_masked_rows_is_the_full_frames_data(model):
    """A donated fit makes its terms from the G-buffer's masked pixels alone (one column of
    rows, each full frame deleted once read): with a visibility map and point lights, for a
    model whose terms name their pixels (Phong: the pixels' flat indices, not the rows') and
    one whose terms do not, its data and start data are the kept G-buffer's, to the last
    bit."""
    from phongfit.fitting._observe import model_data

    spec = pf.get_model(model)
    sc = scene(size=24)
    visibility = np.random.default_rng(3).random((*sc.gbuffer.shape, sc.num_lights)) < 0.7
    g = sc.gbuffer
    images = [np.asarray(pf.render(truth(), sc, lights=[k])) for k in range(sc.num_lights)]
    lights_on = np.eye(sc.num_lights, dtype=bool)
    values, free = spec.parse_known(None, sc.num_lights)

    def data(donate):
        fresh = pf.Scene(sc.camera, sc.lights, pf.GBuffer(
            np.asarray(g.position), np.asarray(g.normal), np.asarray(g.mask), visibility * 0.9))
        out = model_data(spec, fresh, list(images), lights_on, values, free, None, 1.0,
                         donate=donate)[:2]
        return out, fresh.gbuffer

    (want, kept), (got, donated) = data(False), data(True)
    assert not kept.position.is_deleted()
    assert donated.position.is_deleted() and donated.visibility.is_deleted()
    for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
        assert a.shape == b.shape and a.dtype == b.dtype
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_a_donated_fit_is_compared_with_the_simpler_model_on_its_own_copy(tmp_path,
                                                                          monkeypatch):
    """Strauss is compared with the simpler Phong fit of the same images and scene, which
    follows Strauss's (where Strauss's is not exact) and reads its own copy of the masked
    pixels, a column taken before Strauss's fit: donated, Strauss's fit lets go of the
    inputs all the same, and the result, its warnings (noisy data: the comparison is made)
    included, is the kept fit's."""
    from phongfit.fitting import _fit

    path = _stereo(tmp_path)
    order, data = [], _fit.fit_data

    def fit_data(spec, scene, *args, **kwargs):
        order.append((spec.name, scene.gbuffer.shape))
        return data(spec, scene, *args, **kwargs)

    monkeypatch.setattr(_fit, "fit_data", fit_data)
    dataset = pf.load_dataset(path)
    column = (int(np.count_nonzero(dataset.scene.gbuffer.mask)), 1)
    kept = pf.fit(dataset, model="strauss")
    assert order == [("strauss", dataset.scene.gbuffer.shape), ("phong", column)]
    order.clear()
    dataset = pf.load_dataset(path)
    donated = pf.fit(dataset, model="strauss", donate=True)
    assert order == [("strauss", dataset.scene.gbuffer.shape), ("phong", column)]
    assert all(entry.pixels is None for entry in dataset.images)
    assert dataset.scene.gbuffer.position.is_deleted()
    assert donated.warnings == kept.warnings and donated.rmse == kept.rmse
    for field, value in kept.params.to_dict().items():
        np.testing.assert_array_equal(donated.params.to_dict()[field], value)


def test_beyond_its_limit_the_comparison_reads_an_even_sample_on_both_sides(tmp_path,
                                                                            monkeypatch):
    """With more than `SIMPLER_VALUES` pixel-images the simpler fit reads every stride-th
    masked pixel, and the residual it is compared with is the fit's own on those pixels
    (checked against `evaluate`'s residuals there), which the warning says."""
    from phongfit.fitting import _fit, _simpler

    path = _stereo(tmp_path)
    monkeypatch.setattr(_simpler, "SIMPLER_VALUES", 300)
    monkeypatch.setattr(_simpler, "SIMPLER_RATIO", 0.0)  # so that the warning is made
    seen, warning = {}, _fit.simpler_warning

    def simpler_warning(spec, rmse, scale, simpler, comparison=None):
        seen.update(rmse=rmse, comparison=comparison, simpler=simpler)
        return warning(spec, rmse, scale, simpler, comparison)

    monkeypatch.setattr(_fit, "simpler_warning", simpler_warning)
    dataset = pf.load_dataset(path)
    result = pf.fit(dataset, model="strauss")
    index = np.flatnonzero(np.asarray(dataset.scene.gbuffer.mask))
    stride = -(-index.size * len(dataset.images) // 300)
    rows = index[::stride]
    comparison = seen["comparison"]
    assert stride > 1 and (comparison.rows, comparison.pixels) == (rows.size, index.size)
    assert comparison.arguments["scene"].gbuffer.shape == (rows.size, 1)
    assert seen["simpler"].pixels["values_used"] <= 3 * 300
    residuals = [r.reshape(-1, 3)[rows] for r in pf.evaluate(dataset, result).residuals]
    np.testing.assert_allclose(seen["rmse"], np.sqrt(np.nanmean(np.square(residuals))),
                               rtol=1e-9)
    assert seen["rmse"] != result.rmse
    assert any(f"an even sample of {rows.size} of its {index.size} pixels" in w
               for w in result.warnings)


def test_a_donated_multi_view_fit_leaves_the_callers_list_alone():
    """The images of a multi-view fit given as a list: the fit empties its own copy of the
    list, not the caller's; the G-buffer is let go and the fit is the one that keeps it."""
    from helpers import synth_scene

    def views_scene():
        parts = [synth_scene(size=size, seed=1).phongfit_scene() for size in (16, 12)]
        return pf.Scene.from_views([(p.camera, p.gbuffer) for p in parts], parts[0].lights)

    sc, views = views_scene(), [0, 1, 1]
    images = [np.asarray(pf.render(truth(), sc.single_view(v), lights=[i]))
              for i, v in enumerate(views)]
    images = [np.where(np.isfinite(image), image, 0) for image in images]
    kept = pf.fit(sc, images, lights=[[0], [1], [2]], views=views, known={"Ia": 0.3})
    other = views_scene()
    donated = pf.fit(other, images, lights=[[0], [1], [2]], views=views, known={"Ia": 0.3},
                     donate=True)
    assert len(images) == 3 and other.gbuffer.normal.is_deleted()
    np.testing.assert_array_equal(donated.covariance, kept.covariance)


def test_the_cli_donates_what_it_loaded_unless_it_plots_it(tmp_path, monkeypatch):
    from phongfit._cli import main

    path = _stereo(tmp_path)
    given, fit = [], pf.fit

    def recorded(*args, **kwargs):
        given.append(kwargs.get("donate"))
        return fit(*args, **kwargs)

    monkeypatch.setattr(pf, "fit", recorded)
    assert main(["fit", str(path), "--quiet", "--out", str(tmp_path / "r.json")]) == 0
    assert main(["fit", str(path), "--quiet", "--out", str(tmp_path / "r.json"), "--plot",
                 str(tmp_path / "fit.png")]) == 0
    assert given == [True, False] and (tmp_path / "fit.png").is_file()


def test_the_heap_is_trimmed_after_a_stage_of_large_arrays_only(monkeypatch):
    from phongfit import _memory

    trims = []
    monkeypatch.setattr(_memory, "_trim", lambda: trims.append)
    large = {"observed": np.zeros(_memory.WORTH // 8), "terms": [np.zeros(1)]}
    small = {"observed": np.zeros(_memory.WORTH // 8 - 1)}
    _memory.release(small)
    _memory.release(_memory.WORTH - 1)
    assert trims == []
    _memory.release(large)
    _memory.release(_memory.WORTH)
    _memory.release()
    assert trims == [0, 0, 0]


def test_a_small_fit_leaves_the_heap_untrimmed_and_a_large_one_trims_it(monkeypatch):
    from phongfit import _memory

    trims = []
    monkeypatch.setattr(_memory, "_trim", lambda: trims.append)
    sc = scene(size=16)
    image = np.asarray(pf.render(truth(), sc))
    pf.fit(sc, image, known=known_for(truth()), compare=False)
    assert trims == []
    monkeypatch.setattr(_memory, "WORTH", 1)
    pf.fit(sc, image, known=known_for(truth()), compare=False)
    assert len(trims) == 3
