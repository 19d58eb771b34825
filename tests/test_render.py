"""Analytic single-pixel cases of the Phong model."""

import numpy as np
import pytest
from helpers import single_pixel_scene

import phongfit as pf


def params(num_lights=1, **changes):
    values = dict(ra=[0.2, 0.3, 0.4], rd=[0.5, 0.6, 0.7], rs=[0.3, 0.2, 0.1], h=10.0,
                  Ia=[0.5, 0.4, 0.3], IL=[[0.9, 0.8, 0.7]] * num_lights)
    values.update(changes)
    return pf.PhongParams(**values)


def shade_one(p, normal, view, scene_lights, **kwargs):
    return np.asarray(pf.render(p, single_pixel_scene(normal, view, scene_lights), **kwargs))[0, 0]


def test_pure_ambient():
    p = params(rd=0.0, rs=0.0)
    out = shade_one(p, [0, 0, 1], [0, 0, 1], [pf.DirectionalLight([0, 0, 1])])
    np.testing.assert_allclose(out, [0.2 * 0.5, 0.3 * 0.4, 0.4 * 0.3], rtol=1e-14)


@pytest.mark.parametrize("angle", [0.0, 30.0, 60.0, 89.0])
def test_pure_diffuse_at_known_angles(angle):
    p = params(ra=0.0, rs=0.0)
    theta = np.radians(angle)
    light = pf.DirectionalLight([np.sin(theta), 0, np.cos(theta)])
    out = shade_one(p, [0, 0, 1], [0, 0, 1], [light])
    np.testing.assert_allclose(out, np.multiply([0.9, 0.8, 0.7], [0.5, 0.6, 0.7])
                               * np.cos(theta), rtol=1e-12, atol=1e-15)


def test_specular_peak_exactly_at_mirror_direction():
    theta = np.radians(40)
    light = [np.sin(theta), 0, np.cos(theta)]
    mirror = [-np.sin(theta), 0, np.cos(theta)]
    p = params(ra=0.0)
    peak = shade_one(p, [0, 0, 1], mirror, [pf.DirectionalLight(light)])
    expected = np.multiply([0.9, 0.8, 0.7], np.multiply([0.5, 0.6, 0.7], np.cos(theta))
                           + np.array([0.3, 0.2, 0.1]))
    np.testing.assert_allclose(peak, expected, rtol=1e-12)
    # Off the mirror direction, the lobe falls as cos(angle)^h.
    off = np.radians(10)
    view = [-np.sin(theta + off), 0, np.cos(theta + off)]
    lobe = shade_one(p, [0, 0, 1], view, [pf.DirectionalLight(light)])
    np.testing.assert_allclose(lobe - (expected - np.multiply([0.9, 0.8, 0.7], [0.3, 0.2, 0.1])),
                               np.multiply([0.9, 0.8, 0.7], [0.3, 0.2, 0.1]) * np.cos(off) ** 10,
                               rtol=1e-12)


def test_light_behind_the_surface_adds_nothing():
    p = params()
    behind = shade_one(p, [0, 0, 1], [0, 0, 1], [pf.DirectionalLight([0.3, 0, -1])])
    np.testing.assert_allclose(behind, np.multiply(p.Ia, p.ra), rtol=1e-14)


def test_a_light_exactly_at_the_horizon_adds_nothing():
    """N.L = 0 exactly, and the viewer on the mirror direction (R = -L, R.V = 1): the
    specular term is 0 where L.N <= 0, so only the ambient is left."""
    p = params()
    grazing = shade_one(p, [0, 0, 1], [-1, 0, 0], [pf.DirectionalLight([1, 0, 0])])
    np.testing.assert_allclose(grazing, np.multiply(p.Ia, p.ra), rtol=1e-14)


def test_rgb_products_per_channel():
    p = params(ra=[1.0, 0.0, 0.0], rd=[0.0, 1.0, 0.0], rs=[0.0, 0.0, 1.0], Ia=[0.2, 0.9, 0.9],
               IL=[[0.9, 0.3, 0.6]])
    out = shade_one(p, [0, 0, 1], [0, 0, 1], [pf.DirectionalLight([0, 0, 1])])
    np.testing.assert_allclose(out, [0.2, 0.3, 0.6], rtol=1e-14)


def test_scalar_intensity_equals_grey_rgb():
    lights = [pf.DirectionalLight([0.2, 0.1, 1])]
    grey = shade_one(params(Ia=0.4, IL=[0.8]), [0, 0, 1], [0.1, 0, 1], lights)
    rgb = shade_one(params(Ia=[0.4] * 3, IL=[[0.8] * 3]), [0, 0, 1], [0.1, 0, 1], lights)
    np.testing.assert_array_equal(grey, rgb)


def test_lights_subset_and_visibility():
    lights = [pf.DirectionalLight([0, 0, 1]), pf.DirectionalLight([0.5, 0, 1])]
    p = params(num_lights=2)
    both = shade_one(p, [0, 0, 1], [0, 0, 1], lights)
    first = shade_one(p, [0, 0, 1], [0, 0, 1], lights, lights=[0])
    second = shade_one(p, [0, 0, 1], [0, 0, 1], lights, lights=[1])
    ambient = np.multiply(p.Ia, p.ra)
    np.testing.assert_allclose(both - ambient, (first - ambient) + (second - ambient), rtol=1e-13)
    shadowed = pf.render(p, single_pixel_scene([0, 0, 1], [0, 0, 1], lights,
                                               visibility=np.array([[[0.0, 1.0]]])))
    np.testing.assert_allclose(np.asarray(shadowed)[0, 0], second, rtol=1e-13)


def test_point_light_and_eye_camera_use_positions():
    gbuffer = pf.GBuffer(np.array([[[1.0, 0, 0]]]), np.array([[[0, 0, 1.0]]]), [[True]])
    scene = pf.Scene(pf.EyeCamera([1, 0, 5]), [pf.PointLight([1, 3, 3])], gbuffer)
    p = params(ra=0.0, rs=0.0)
    out = np.asarray(pf.render(p, scene))[0, 0]
    cos = 3 / np.sqrt(18)
    np.testing.assert_allclose(out, np.multiply([0.9, 0.8, 0.7], [0.5, 0.6, 0.7]) * cos,
                               rtol=1e-12)


def test_outside_the_mask_is_zero_and_ignored():
    normal = np.array([[[0, 0, 1.0], [np.nan, np.nan, np.nan]]])
    gbuffer = pf.GBuffer(np.zeros((1, 2, 3)), normal, [[True, False]])
    scene = pf.Scene(pf.DistantCamera([0, 0, 1]), [pf.DirectionalLight([0, 0, 1])], gbuffer)
    out = np.asarray(pf.render(params(), scene))
    assert np.all(np.isfinite(out)) and np.all(out[0, 1] == 0) and np.all(out[0, 0] > 0)


def test_light_intensities_may_mix_grey_numbers_and_rgb():
    mixed = pf.PhongParams(0.1, 0.2, 0.3, 5.0, 0.4, [[0.5, 0.6, 0.7], 0.8])
    np.testing.assert_array_equal(np.asarray(mixed.IL), [[0.5, 0.6, 0.7], [0.8, 0.8, 0.8]])
    with pytest.raises(pf.InputError, match="IL"):
        pf.PhongParams(0.1, 0.2, 0.3, 5.0, 0.4, 0.8)
