"""The dataset format on disk, image decoding, and the command line."""

import json
import os
import subprocess
import sys

import numpy as np
import png
import pytest
from helpers import relative_error

import data_synth as ds
import phongfit as pf
from phongfit._cli import main


@pytest.fixture(scope="module")
def dataset_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("data") / "sphere"
    ds.write_dataset(out, "sphere", size=32, num_lights=3, seed=3, material="satin")
    return out


def test_sixteen_bit_png_is_read_at_full_depth(tmp_path):
    values = (np.arange(4 * 5 * 3, dtype=np.uint16).reshape(4, 5, 3) * 997 + 13) % 65535
    assert np.any(values % 257 != 0)
    with open(tmp_path / "f.png", "wb") as handle:
        png.Writer(5, 4, greyscale=False, bitdepth=16).write(handle, values.reshape(4, -1))
    raw, full_range = pf.io._imageio.read_raw(tmp_path / "f.png")
    assert full_range == 65535
    np.testing.assert_array_equal(raw, values)
    linear = pf.read_image(tmp_path / "f.png", "linear")
    np.testing.assert_allclose(linear, values / 65535.0, rtol=0, atol=1e-15)


def test_srgb_eight_bit_decodes_to_the_iec_curve(tmp_path):
    codes = np.arange(256, dtype=np.uint8)
    image = np.stack([codes] * 3, -1).reshape(16, 16, 3)
    with open(tmp_path / "s.png", "wb") as handle:
        png.Writer(16, 16, greyscale=False, bitdepth=8).write(handle, image.reshape(16, -1))
    decoded = pf.read_image(tmp_path / "s.png")[..., 0].ravel()
    c = codes / 255.0
    expected = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    np.testing.assert_allclose(decoded, expected, rtol=1e-15)
    assert decoded[255] == 1.0 and decoded[0] == 0.0
    np.testing.assert_allclose(pf.srgb_decode(pf.srgb_encode(c)), c, atol=1e-15)
    # Every 16-bit code, which puts codes on both sides of the curve's 0.04045 threshold.
    fine = np.arange(65536) / 65535
    exact = np.where(fine <= 0.04045, fine / 12.92, ((fine + 0.055) / 1.055) ** 2.4)
    np.testing.assert_allclose(pf.srgb_decode(fine), exact, rtol=1e-15)
    np.testing.assert_allclose(pf.srgb_encode(exact), fine, atol=1e-12)


def test_grey_and_rgba_images(tmp_path):
    grey = np.arange(12, dtype=np.uint8).reshape(3, 4) * 20
    with open(tmp_path / "g.png", "wb") as handle:
        png.Writer(4, 3, greyscale=True, bitdepth=8).write(handle, grey)
    out = pf.read_image(tmp_path / "g.png", "linear")
    assert out.shape == (3, 4, 3) and np.all(out[..., 0] == out[..., 2])
    rgba = np.random.default_rng(0).integers(0, 255, (3, 4, 4)).astype(np.uint8)
    with open(tmp_path / "a.png", "wb") as handle:
        png.Writer(4, 3, greyscale=False, alpha=True, bitdepth=8).write(handle,
                                                                          rgba.reshape(3, -1))
    np.testing.assert_allclose(pf.read_image(tmp_path / "a.png", "linear"), rgba[..., :3] / 255)


@pytest.mark.parametrize("name", ["f.tif", "f.exr", "f.npy"])
def test_float_formats_round_trip(tmp_path, name):
    image = np.random.default_rng(0).random((6, 5, 3))
    pf.write_image(tmp_path / name, image)
    np.testing.assert_allclose(pf.read_image(tmp_path / name), image, rtol=1e-6)


def test_npy_headers_are_parsed_one_thread_at_a_time(tmp_path, monkeypatch):
    """numpy parses a .npy header with `ast.literal_eval`, which on CPython 3.11 can fail with
    "AST constructor recursion depth mismatch" when two threads parse at once; a dataset's
    images are decoded on a thread pool. Each parse is slowed here so that unguarded threads
    would overlap."""
    import ast
    import threading
    import time
    from concurrent.futures import ThreadPoolExecutor

    images = [np.full((4, 5, 3), k / 8) for k in range(8)]
    for k, image in enumerate(images):
        np.save(tmp_path / f"i{k}.npy", image)
    inside, most, lock = [0], [0], threading.Lock()
    literal_eval = ast.literal_eval

    def slow_literal_eval(text):
        with lock:
            inside[0] += 1
            most[0] = max(most[0], inside[0])
        time.sleep(0.02)
        try:
            return literal_eval(text)
        finally:
            with lock:
                inside[0] -= 1

    monkeypatch.setattr(ast, "literal_eval", slow_literal_eval)
    with ThreadPoolExecutor(4) as pool:
        read = list(pool.map(lambda k: pf.read_image(tmp_path / f"i{k}.npy"), range(8)))
    assert most[0] == 1
    for got, want in zip(read, images):
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("layout", ["fortran", "big-endian", "float32", "uint16"])
def test_npy_images_are_read_in_every_layout_numpy_writes(tmp_path, layout):
    image = np.random.default_rng(0).random((5, 7, 3))
    stored = {"fortran": np.asfortranarray(image), "big-endian": image.astype(">f8"),
              "float32": image.astype(np.float32),
              "uint16": (image * 65535).round().astype(np.uint16)}[layout]
    np.save(tmp_path / "i.npy", stored)
    want = stored / 65535 if layout == "uint16" else stored
    np.testing.assert_allclose(pf.read_image(tmp_path / "i.npy", "linear"), want, rtol=1e-15)


def test_a_truncated_npy_image_is_named_with_what_is_missing(tmp_path):
    np.save(tmp_path / "i.npy", np.ones((4, 5, 3)))
    whole = (tmp_path / "i.npy").read_bytes()
    (tmp_path / "i.npy").write_bytes(whole[:-24])
    with pytest.raises(pf.InputError) as error:
        pf.read_image(tmp_path / "i.npy")
    assert error.value.file == str(tmp_path / "i.npy")
    assert "60 elements" in str(error.value) and "read 57" in str(error.value)


def test_round_trip_synth_fit_render(dataset_dir):
    dataset = pf.load_dataset(dataset_dir)
    result = pf.fit(dataset)
    assert result.ok
    # 16-bit quantisation is the only noise: recovery to about 1e-4.
    assert relative_error(result.params, dataset.truth).max() < 1e-3
    for entry in dataset.images:
        rendered = np.asarray(pf.render(result.params, dataset.scene, lights=entry.lights))
        mask = np.asarray(dataset.scene.gbuffer.mask)
        assert np.abs(rendered - entry.pixels)[mask].max() < 1e-4


def test_cli_fit_writes_a_result_that_parses_back(dataset_dir, tmp_path, capsys):
    out = tmp_path / "result.json"
    before = {p.name: p.read_bytes() for p in dataset_dir.iterdir()}
    code = main(["fit", str(dataset_dir), "--out", str(out), "--quiet"])
    assert code == 0
    doc = json.loads(out.read_text())
    params = pf.PhongParams.from_dict(doc["params"])
    truth = pf.load_dataset(dataset_dir).truth
    assert relative_error(params, truth).max() < 1e-3
    for key in ("stderr", "rmse", "converged", "steps", "identifiability", "pixels",
                "warnings", "phongfit_version"):
        assert key in doc
    assert {p.name: p.read_bytes() for p in dataset_dir.iterdir()} == before  # untouched
    assert not (dataset_dir / "result.json").exists()


def test_cli_render_reproduces_the_observed_files(dataset_dir, tmp_path):
    params = tmp_path / "p.json"
    params.write_text(json.dumps(pf.load_dataset(dataset_dir).truth.to_dict()))
    assert main(["render", str(dataset_dir), "--params", str(params), "--out",
                 str(tmp_path / "r"), "--quiet"]) == 0
    observed = pf.io._imageio.read_raw(dataset_dir / "image_000.png")[0].astype(int)
    rendered = pf.io._imageio.read_raw(tmp_path / "r" / "image_000.png")[0].astype(int)
    assert rendered.dtype == observed.dtype and np.abs(rendered - observed).max() <= 1


def test_cli_check_reports_gauges(dataset_dir, tmp_path, capsys):
    # With Ia and IL[0] known, nothing needs a gauge.
    assert main(["check", str(dataset_dir)]) == 0
    out = capsys.readouterr().out
    assert "every parameter is determined" in out and "gauge needed" not in out
    # With nothing known: the Ia*ra and IL*(rd, rs) gauges, per channel.
    bare = ds.write_dataset(tmp_path / "bare", "sphere", size=24, seed=1, known=())
    assert main(["check", str(bare)]) == 0
    out = capsys.readouterr().out
    gauges = [line for line in out.splitlines() if line.startswith("gauge needed:")]
    assert len(gauges) == 6
    for channel in "rgb":
        assert any(f"Ia.{channel} = 1" in line for line in gauges)
        assert any(f"IL[0].{channel} = 1" in line for line in gauges)


def _corrupt(src, tmp_path, edit):
    import shutil

    dst = tmp_path / "bad"
    shutil.copytree(src, dst)
    edit(dst)
    return dst


def _edit_scene(change):
    def edit(path):
        doc = json.loads((path / "scene.json").read_text())
        change(doc)
        (path / "scene.json").write_text(json.dumps(doc))
    return edit


def _edit_gbuffer(change):
    def edit(path):
        arrays = dict(np.load(path / "gbuffer.npz"))
        change(arrays)
        np.savez(path / "gbuffer.npz", **arrays)
    return edit


def _nan_normal(arrays):
    rows, cols = np.nonzero(arrays["mask"])
    arrays["normal"][rows[0], cols[0]] = np.nan


def _damage_position_member(path):
    """Bytes changed inside the deflated position array, the zip's directory intact: the
    member fails only when it is read (after the mask)."""
    raw = bytearray((path / "gbuffer.npz").read_bytes())
    at = raw.index(b"position.npy") + 200
    raw[at:at + 64] = bytes(64)
    (path / "gbuffer.npz").write_bytes(bytes(raw))


BAD = {
    "missing scene.json": (lambda p: (p / "scene.json").unlink(), "scene.json"),
    "malformed scene.json": (lambda p: (p / "scene.json").write_text("{not json"), "JSON"),
    "missing image": (lambda p: (p / "image_000.png").unlink(), "image_000.png"),
    "missing gbuffer": (lambda p: (p / "gbuffer.npz").unlink(), "gbuffer.npz"),
    "wrong array shape": (_edit_gbuffer(lambda a: a.update(normal=a["normal"][..., :2])),
                          "normal"),
    "image size differs": (_edit_gbuffer(lambda a: a.update(
        position=a["position"][:-1], normal=a["normal"][:-1], mask=a["mask"][:-1])),
        "G-buffer"),
    "light index out of range": (_edit_scene(lambda d: d["images"][0].update(lights=[0, 7])),
                                 "lights"),
    "light without position": (_edit_scene(lambda d: d["lights"][0].pop("position")),
                               "position"),
    "NaN normal in mask": (_edit_gbuffer(_nan_normal), "normal"),
    "position not numbers": (_edit_gbuffer(lambda a: a.update(
        position=np.full(a["position"].shape, "x"))), "expected numbers, got an array of <U1"),
    "damaged G-buffer member": (_damage_position_member, "cannot read the G-buffer"),
    "empty mask": (_edit_gbuffer(lambda a: a.update(mask=np.zeros_like(a["mask"]))), "mask"),
    "negative known intensity": (_edit_scene(lambda d: d["known"].update(Ia=[-0.1, 0.2, 0.3])),
                                 "known.Ia"),
    "truncated image": (lambda p: (p / "image_000.png").write_bytes(
        (p / "image_000.png").read_bytes()[:100]), "image_000.png"),
}


@pytest.mark.parametrize("case", BAD)
def test_bad_input_exits_2_with_a_message(dataset_dir, tmp_path, capsys, case):
    edit, expected = BAD[case]
    bad = _corrupt(dataset_dir, tmp_path, edit)
    code = main(["fit", str(bad), "--out", str(tmp_path / "r.json"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert expected in err and "Traceback" not in err
    assert not (tmp_path / "r.json").exists()


def test_cli_as_a_subprocess(dataset_dir, tmp_path):
    bad = tmp_path / "missing"
    proc = subprocess.run([sys.executable, "-m", "phongfit", "fit", str(bad)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "does not exist" in proc.stderr
    assert "Traceback" not in proc.stderr
    out = tmp_path / "r.json"
    proc = subprocess.run([sys.executable, "-m", "phongfit", "fit", str(dataset_dir),
                           "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "rmse" in proc.stdout and json.loads(out.read_text())["converged"]


def test_the_program_ends_with_what_it_printed_flushed():
    """`phongfit` ends its process at once after the command (no interpreter teardown): what
    it printed to a pipe, block-buffered, still arrives, and its exit code."""
    buffered = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    proc = subprocess.run([sys.executable, "-m", "phongfit", "--version"], env=buffered,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and proc.stdout.strip() == pf.__version__, proc


def test_cli_plot_writes_a_figure(dataset_dir, tmp_path):
    figure = tmp_path / "fit.png"
    assert main(["fit", str(dataset_dir), "--out", str(tmp_path / "r.json"), "--quiet",
                 "--plot", str(figure)]) == 0
    raw, _ = pf.io._imageio.read_raw(figure)
    assert raw.shape[0] > 200 and raw.shape[1] > 200
    doc = json.loads((tmp_path / "r.json").read_text())
    assert len(doc["loss_history"]) >= doc["steps"]


def test_cli_synth_writes_a_dataset_with_truth(tmp_path):
    out = tmp_path / "s"
    assert main(["synth", "cylinder", "--lights", "2", "--size", "24", "--seed", "3",
                 "--material", "ceramic", "--out", str(out)]) == 0
    dataset = pf.load_dataset(out)
    assert dataset.truth is not None and dataset.scene.num_lights == 2
    assert main(["synth", "cylinder", "--size", "24", "--out", str(out)]) == 2


def test_a_default_cli_fit_lands_in_the_persistent_compilation_cache(dataset_dir, tmp_path):
    """Without --plot the CLI records no loss history, so no host callback keeps the
    compiled fit out of JAX's persistent cache; progress comes from a heartbeat thread. The
    traced solve is stored beside it (`phongfit.fitting._stored`), and XLA's program of it,
    `jit_call` of the stored export, is cached. A second process reads both and gives the
    same result (a stored solve must work in a new process, not only in the one that wrote
    it: a serialised executable, tried once, gave the same fit there and died with SIGSEGV in
    the next).

    The folder is bounded: the first run finds it over its limit (`PHONGFIT_CACHE_MAX_MB`)
    with an old entry, and as it ends removes that entry and keeps its own."""
    cache = tmp_path / "cache"
    cache.mkdir()
    old = cache / "jit_old-0123-cache"
    with open(old, "wb") as handle:
        handle.truncate(64 * 2**20)  # sparse: a size, no disk
    os.utime(old, (1e9, 1e9))
    results = []
    for run, limit in (("first", "48"), ("second", "")):
        out = tmp_path / f"{run}.json"
        env = {**os.environ, "PHONGFIT_CACHE": str(cache), "PHONGFIT_CACHE_MAX_MB": limit}
        proc = subprocess.run([sys.executable, "-m", "phongfit", "fit", str(dataset_dir),
                               "--out", str(out)], capture_output=True, text=True,
                              timeout=300, env=env)
        assert proc.returncode == 0, (run, proc.returncode, proc.stderr)
        results.append(json.loads(out.read_text()))
        assert len(list((cache / "phongfit-solves").glob("*.jaxexport"))) == 1
        assert not old.exists()
    assert any(p.name.startswith("jit_call-") for p in cache.iterdir()), sorted(
        p.name for p in cache.iterdir())
    assert results[0]["params"] == results[1]["params"]
    assert results[0]["steps"] == results[1]["steps"]


FLOAT32_LOAD = """
import sys
import jax
jax.config.update("jax_enable_x64", False)
import numpy as np
import phongfit as pf
dataset = pf.load_dataset(sys.argv[1])
pixels = [e.pixels for e in dataset.images]
assert all(p.dtype == np.float32 for p in pixels), [p.dtype for p in pixels]
np.save(sys.argv[2], np.stack(pixels))
as64 = [p.astype(np.float64) for p in pixels]
lights = [e.lights for e in dataset.images]
a = pf.fit(dataset.scene, pixels, lights=lights, known=dataset.known, compare=False)
b = pf.fit(dataset.scene, as64, lights=lights, known=dataset.known, compare=False)
assert np.array_equal(pf.get_model("phong").to_vector(a.params),
                      pf.get_model("phong").to_vector(b.params))
print("ok")
"""


def test_a_float32_session_loads_float32_pixels_and_fits_them_as_float64_ones(dataset_dir,
                                                                             tmp_path):
    """With float64 off, the images are held in float32 (half the bytes), the values a
    float64 load casts to; a fit of them equals, bit for bit, the fit of the same values
    given as float64."""
    out = tmp_path / "pixels.npy"
    run = subprocess.run([sys.executable, "-c", FLOAT32_LOAD, str(dataset_dir), str(out)],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0 and run.stdout.strip().endswith("ok"), run.stderr[-2000:]
    wide = np.stack([e.pixels for e in pf.load_dataset(dataset_dir).images])
    assert wide.dtype == np.float64
    np.testing.assert_array_equal(np.load(out), wide.astype(np.float32))
