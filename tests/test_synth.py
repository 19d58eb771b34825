"""data_synth: geometry, shadows, determinism, datasets that fit back, quantisation."""

import hashlib

import numpy as np
import pytest
from helpers import relative_error

import data_synth as ds
import phongfit as pf


def test_sphere_normals_are_the_analytic_ones():
    position, normal, mask, _ = ds._synth.geometry("sphere", size=48)
    assert mask.sum() > 300
    np.testing.assert_allclose(normal[mask], position[mask], atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(position[mask], axis=-1), 1.0, atol=1e-9)


def test_marching_cubes_sphere_matches_the_analytic_sphere():
    camera = ds.Pinhole()
    position, normal, mask, _ = ds._synth.geometry("sphere", size=64, camera=camera)
    mesh = ds.implicit_mesh(lambda x, y, z: np.sqrt(x**2 + y**2 + z**2) - 1.0, 1.3, 56)
    m_position, m_normal, m_mask = ds.rasterize(mesh, camera, 64)
    iou = (mask & m_mask).sum() / (mask | m_mask).sum()
    assert iou >= 0.98, iou
    both = mask & m_mask
    angle = np.degrees(np.arccos(np.clip(np.sum(normal[both] * m_normal[both], -1), -1, 1)))
    assert np.percentile(angle, 99) < 3.0 and angle.mean() < 1.0, angle.max()


def test_shadow_of_a_sphere_on_a_plane_falls_where_geometry_says():
    light = {"type": "directional", "direction": [0.0, 1.0, 0.0]}
    shapes = [ds.Sphere((0, 0, 0), 0.8), ds.Plane((0, -0.8, 0), (0, 1, 0), 2.5)]
    camera = ds.Pinhole(eye=(0.0, 3.0, 3.0))
    position, normal, mask = ds.gbuffer_arrays(shapes, camera, 64)
    vis = ds.shadow_visibility(shapes, position, normal, mask, [light])[..., 0]
    on_plane = mask & (np.abs(position[..., 1] + 0.8) < 1e-9)
    under = np.hypot(position[..., 0], position[..., 2]) < 0.8
    assert on_plane.sum() > 100
    # Straight up from under the sphere is blocked; elsewhere the plane is lit.
    assert np.all(vis[on_plane & under] == 0)
    assert np.all(vis[on_plane & (np.hypot(position[..., 0], position[..., 2]) > 0.82)] == 1)


def _digest(path):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(path.iterdir())}


def test_same_seed_gives_byte_identical_datasets(tmp_path):
    for name, seed in (("a", 5), ("b", 5), ("c", 6)):
        ds.write_dataset(tmp_path / name, "sphere", size=24, noise=0.01, seed=seed)
    assert _digest(tmp_path / "a") == _digest(tmp_path / "b")
    assert _digest(tmp_path / "a") != _digest(tmp_path / "c")


@pytest.mark.parametrize("shape", ["sphere", "plane-sphere", "cylinder", "torus",
                                   "torus-mesh"])
def test_written_datasets_fit_back_to_their_truth(tmp_path, shape):
    path = ds.write_dataset(tmp_path / shape, shape, size=32, seed=2, file_format="npy")
    dataset = pf.load_dataset(path)
    result = pf.fit(dataset)
    assert result.ok, result.warnings
    assert relative_error(result.params, dataset.truth).max() < 1e-6


def test_photometric_stereo_capture_fits_back(tmp_path):
    path = ds.write_dataset(tmp_path / "ps", "sphere", size=32, seed=4, capture="stereo",
                            file_format="exr")
    dataset = pf.load_dataset(path)
    assert [e.lights for e in dataset.images] == [(0,), (1,), (2,)]
    result = pf.fit(dataset)
    assert result.ok and relative_error(result.params, dataset.truth).max() < 1e-5


@pytest.mark.parametrize("bits", [8, 16])
def test_quantised_srgb_decodes_within_half_a_step(bits):
    rng = np.random.default_rng(0)
    linear = rng.random((16, 16, 3))
    recorded = ds.Sensor(bits=bits, encoding="srgb").apply(linear, rng)
    step = 1 / (2**bits - 1)
    # Half a step in the encoded domain, carried through the curve's slope.
    encoded_error = np.abs(pf.srgb_encode(recorded) - pf.srgb_encode(linear))
    assert encoded_error.max() <= step / 2 + 1e-12


def test_sensor_effects():
    rng = np.random.default_rng(0)
    image = np.full((64, 64, 3), 0.5)
    noisy = ds.Sensor(read_noise=0.02, clip=False).apply(image, rng)
    assert abs(noisy.std() - 0.02) < 0.002
    shot = ds.Sensor(gain=1000.0, clip=False).apply(image, rng)
    assert abs(shot.std() - np.sqrt(0.5 / 1000)) < 0.002
    clipped = ds.Sensor(exposure=3.0).apply(image, rng)
    assert clipped.max() == 1.0


def test_highlight_light_puts_a_highlight_in_view():
    scene = ds.make_scene("sphere", size=32, num_lights=1, seed=9)
    geometry = pf.shading_geometry(scene.phongfit_scene())
    assert np.asarray(geometry.specular(200.0)).max() > 0.5


def test_obj_and_ply_meshes(tmp_path):
    obj = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"
    (tmp_path / "t.obj").write_text(obj)
    ply = ("ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\n"
           "property float z\nelement face 4\nproperty list uchar int vertex_indices\n"
           "end_header\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n")
    (tmp_path / "t.ply").write_text(ply)
    a, b = ds.load_mesh(tmp_path / "t.obj"), ds.load_mesh(tmp_path / "t.ply")
    np.testing.assert_array_equal(a.faces, b.faces)
    _, _, mask = ds.rasterize(a, ds.Pinhole(eye=(2.0, 2.0, 2.0)), 32)
    assert mask.sum() > 50


def test_ray_cast_torus_matches_its_marching_cubes_mesh():
    camera = ds.Pinhole(eye=(0.0, 2.0, 3.5))
    position, normal, mask = ds.gbuffer_arrays([ds.Torus()], camera, 48)
    assert np.abs(ds.Torus()._distance(position[mask])).max() < 1e-9
    _, m_normal, m_mask = ds.rasterize(ds.implicit_mesh(ds.torus_function(), 1.3, 56),
                                       camera, 48)
    both = mask & m_mask
    assert both.sum() / (mask | m_mask).sum() >= 0.98
    assert np.degrees(np.arccos(np.clip(np.sum(normal[both] * m_normal[both], -1), -1, 1)
                                )).mean() < 1.0


def test_light_presets():
    scene = ds.make_scene("sphere", size=16, light_preset="key-fill-rim")
    assert [li["type"] for li in scene.lights] == ["point", "point", "directional"]
    assert len(ds.make_scene("sphere", size=16, light_preset="ring").lights) == 6


def test_synth_tif_with_bits_writes_integer_tiff(tmp_path):
    import tifffile

    from phongfit._cli import main

    out = tmp_path / "t"
    assert main(["synth", "sphere", "--size", "16", "--format", "tif", "--bits", "16",
                 "--material", "satin", "--out", str(out)]) == 0
    stored = tifffile.imread(out / "image_000.tif")
    assert stored.dtype == np.uint16
    dataset = pf.load_dataset(out)
    truth = np.asarray(pf.render(dataset.truth, dataset.scene))
    mask = np.asarray(dataset.scene.gbuffer.mask)
    # sRGB-encoded 16-bit: the decoded values are the truth to well under 1e-3.
    assert np.abs(dataset.images[0].pixels - np.clip(truth, 0, 1))[mask].max() < 1e-3


def test_synth_takes_more_than_sixteen_lights(tmp_path):
    from phongfit._cli import main

    out = tmp_path / "many"
    assert main(["synth", "sphere", "--size", "16", "--lights", "20", "--capture", "stereo",
                 "--out", str(out)]) == 0
    assert len(pf.load_dataset(out).images) == 20
    assert main(["synth", "sphere", "--lights", "0", "--out", str(tmp_path / "none")]) == 2
