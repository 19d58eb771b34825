"""Each model's shading pinned by values computed here, in plain NumPy, from the papers'
formulas (not by calling the model), at points that include grazing angles, a light behind
the surface (no specular even where R.V > 0), R.V <= 0 and h = 1. The constants are written
out again here (Strauss's kf, ks, kj and exponent 3 / (1 - s); the normalisation (h + 2) /
(2 pi)), so changing one in the library fails a test. GGX's points are in test_ggx.py."""

import numpy as np
import pytest
from helpers import single_pixel_scene

import phongfit as pf


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def phong_reference(model, n, light, v, ra, rd, rs, h, Ia, IL, *, gate=True):
    """Phong (1975) with the ambient term; Blinn (1977) for the half vector; Lewis (1994)
    for the normalisation. The specular term is 0 where L.N <= 0 (`gate`)."""
    n, light, v = _unit(n), _unit(light), _unit(v)
    ambient = np.multiply(ra, Ia)
    nl = n @ light
    if nl <= 0 and gate:
        return ambient
    if model == "blinn-phong":
        cosine = n @ _unit(light + v)
    else:
        cosine = (2 * nl * n - light) @ v
    lobe = max(cosine, 0.0) ** h
    if model == "normalized-phong":
        lobe *= (h + 2) / (2 * np.pi)
    return ambient + np.multiply(IL, np.multiply(rd, nl) + np.multiply(rs, lobe))


def strauss_reference(n, light, v, c, s, m, t, Ia, IL, *, kf=1.12, ks=1.01, kj=0.1,
                      exponent=lambda s: 3 / (1 - s)):
    """Strauss (1990), IEEE CG&A 10(6), with kf = 1.12, ks = 1.01, kj = 0.1."""
    fresnel = lambda x: ((1 / (x - kf) ** 2 - 1 / kf**2)  # noqa: E731
                         / (1 / (1 - kf) ** 2 - 1 / kf**2))
    shadow = lambda x: ((1 / (1 - ks) ** 2 - 1 / (x - ks) ** 2)  # noqa: E731
                        / (1 / (1 - ks) ** 2 - 1 / ks**2))
    n, light, v = _unit(n), _unit(light), _unit(v)
    c = np.asarray(c, float)
    rd = (1 - s**3) * (1 - t)
    d = 1 - m * s
    exponent = exponent(s)
    rn = (1 - t) - rd
    out = np.multiply(Ia, rd * c)
    nl = n @ light
    if nl <= 0:
        return out
    alpha = np.arccos(min(nl, 1.0)) / (np.pi / 2)
    beta = np.arccos(min(max(n @ v, 0.0), 1.0)) / (np.pi / 2)
    j = fresnel(alpha) * shadow(alpha) * shadow(beta)
    rj = min(1.0, rn + (rn + kj) * j)
    highlight_colour = 1 + m * (1 - fresnel(alpha)) * (c - 1)
    rv = (2 * nl * n - light) @ v
    specular = max(rv, 0.0) ** exponent * rj * highlight_colour if rv > 0 else 0.0
    return out + np.multiply(IL, nl * d * rd * c + specular)


POINTS = {  # (N, L, V)
    "head-on, mirror direction": ((0, 0, 1), (0, 0, 1), (0, 0, 1)),
    "near the mirror direction": ((0, 0, 1), (0.3, 0.1, 1), (-0.25, -0.1, 1)),
    "off the mirror direction": ((0, 0, 1), (0.3, 0.1, 1), (-0.5, 0.4, 1)),
    "grazing light": ((0, 0, 1), (1, 0, 0.05), (-1, 0.02, 0.3)),
    "grazing view": ((0, 1, 1), (0, 0.2, 1), (0, 1, 0.03)),
    "light behind, R.V > 0": ((0, 0, 1), (0.3, 0, -1), (0.3, 0, -1)),
    "R.V <= 0": ((0, 0, 1), (1, 0, 0.5), (1, 0, 0.5)),
}
PHONG = dict(ra=[0.1, 0.2, 0.3], rd=[0.6, 0.4, 0.2], rs=[0.5, 0.45, 0.4], Ia=[0.5, 0.4, 0.3],
             IL=[0.9, 0.8, 0.7])


@pytest.mark.parametrize("model", ["phong", "blinn-phong", "normalized-phong"])
@pytest.mark.parametrize("h", [1.0, 7.5])
@pytest.mark.parametrize("point", POINTS)
def test_phong_family_shading_matches_the_formula(model, h, point):
    n, light, v = POINTS[point]
    params = pf.PhongParams(PHONG["ra"], PHONG["rd"], PHONG["rs"], h, PHONG["Ia"],
                            [PHONG["IL"]])
    sc = single_pixel_scene(_unit(n), _unit(v), [pf.DirectionalLight(_unit(light))])
    shaded = np.asarray(pf.render(params, sc, model=model))[0, 0]
    expected = phong_reference(model, n, light, v, h=h, **PHONG)
    np.testing.assert_allclose(shaded, expected, rtol=1e-12, atol=1e-15)


STRAUSS_MATERIALS = {  # (s, m, t)
    "plastic": (0.6, 0.0, 0.0),
    "metal": (0.8, 0.9, 0.0),
    "rough, half metal, translucent": (0.3, 0.5, 0.2),
}


@pytest.mark.parametrize("material", STRAUSS_MATERIALS)
@pytest.mark.parametrize("point", POINTS)
def test_strauss_shading_matches_the_paper(material, point):
    n, light, v = POINTS[point]
    s, m, t = STRAUSS_MATERIALS[material]
    c, Ia, IL = [0.9, 0.6, 0.2], [0.2, 0.25, 0.3], [0.9, 0.8, 0.7]
    params = pf.StraussParams(c, s, m, t, Ia, [IL])
    sc = single_pixel_scene(_unit(n), _unit(v), [pf.DirectionalLight(_unit(light))])
    shaded = np.asarray(pf.render(params, sc))[0, 0]
    expected = strauss_reference(n, light, v, c, s, m, t, Ia, IL)
    np.testing.assert_allclose(shaded, expected, rtol=1e-12, atol=1e-15)


PERTURBED = {"kf": dict(kf=1.13), "ks": dict(ks=1.02), "kj": dict(kj=0.11),
             "exponent": dict(exponent=lambda s: 3.1 / (1 - s))}


@pytest.mark.parametrize("constant", PERTURBED)
def test_the_strauss_points_see_each_constant(constant):
    """The table pins a constant only if some point's value moves, far beyond the test's
    tolerance, when the constant does."""
    change = 0.0
    for n, light, v in POINTS.values():
        for s, m, t in STRAUSS_MATERIALS.values():
            args = (n, light, v, [0.9, 0.6, 0.2], s, m, t, [0.2, 0.25, 0.3], [0.9, 0.8, 0.7])
            base = strauss_reference(*args)
            moved = strauss_reference(*args, **PERTURBED[constant])
            change = max(change, float(np.max(np.abs(moved - base) / np.abs(base))))
    assert change > 1e-6, constant


def test_the_phong_points_see_the_light_behind_gate():
    n, light, v = POINTS["light behind, R.V > 0"]
    args = ("phong", n, light, v)
    gated = phong_reference(*args, h=7.5, **PHONG)
    ungated = phong_reference(*args, h=7.5, **PHONG, gate=False)
    assert np.all(np.abs(ungated - gated) > 1e-3)
