"""`phongfit plan`: choosing the lights that pin down what is uncertain."""

import json

import numpy as np
import pytest
from helpers import MODEL_CASES

import phongfit as pf
from phongfit._cli import main


def _patch_scene(size=24, half_angle=20.0):
    """A unit sphere seen from +z (orthographic) through a mask that keeps only normals
    within `half_angle` degrees of +z: a small, nearly flat visible patch."""
    y, x = np.mgrid[1:-1:size * 1j, -1:1:size * 1j]
    z = np.sqrt(np.clip(1 - x**2 - y**2, 0, None))
    normal = np.stack([x, y, z], -1)
    inside = (x**2 + y**2 < 1) & (z > np.cos(np.radians(half_angle)))
    normal = np.where(inside[..., None], normal / np.maximum(np.linalg.norm(
        normal, axis=-1, keepdims=True), 1e-12), 0)
    gbuffer = pf.GBuffer(normal, normal, inside)
    return pf.Scene(pf.DistantCamera([0, 0, 1]), [pf.DirectionalLight([0, 0, 1])], gbuffer)


GLOSSY = pf.PhongParams(ra=[0.1] * 3, rd=[0.5, 0.4, 0.3], rs=[0.5] * 3, h=80.0, Ia=0.3,
                        IL=[[1.0] * 3])


def test_the_planner_picks_lights_whose_highlight_falls_on_the_visible_patch():
    """Half the candidates (elevation 75 degrees) put the mirror direction of the viewer
    on the visible patch; the other half (elevation 15 degrees) put it far outside. A
    narrow highlight (h = 80) is only measured from the first: the planner, asked for h and
    rs, picks only those."""
    scene = _patch_scene()
    candidates = pf.ring(8, 75.0) + pf.ring(8, 15.0)
    plan = pf.plan(scene, candidates, prior=GLOSSY, images=3, target=["h", "rs"])
    assert len(set(plan.chosen)) == 3
    for c in plan.chosen:
        light = np.asarray(candidates[c].direction)
        half = (light + [0, 0, 1]) / np.linalg.norm(light + [0, 0, 1])
        assert np.degrees(np.arccos(half[2])) < 20.0, (c, light)


def test_predicted_errors_are_the_cramer_rao_bound_of_the_design():
    scene = _patch_scene(half_angle=60.0)
    candidates = pf.hemisphere(24)
    plan = pf.plan(scene, candidates, prior=GLOSSY, images=4, noise=0.02)
    chosen = pf.Scene(scene.camera, [candidates[c] for c in plan.chosen], scene.gbuffer)
    params = pf.PhongParams(GLOSSY.ra, GLOSSY.rd, GLOSSY.rs, GLOSSY.h, GLOSSY.Ia,
                            [[1.0] * 3] * 4)
    bound = pf.cramer_rao_bound(chosen, params, sigma=0.02, lights=[[0], [1], [2], [3]],
                                known={"Ia": 0.3, "IL": [[1.0] * 3] * 4})
    names = pf.get_model("phong").names(4)
    expected = {n: np.sqrt(bound[i, i]) for i, n in enumerate(names) if bound[i, i] > 0}
    predicted = dict(zip(plan.names, plan.stderr[-1]))
    assert set(predicted) == set(expected)
    for name in expected:
        assert predicted[name] == pytest.approx(expected[name], rel=1e-8), name
    # Fewer images leave some of it undetermined, and the report says what, when.
    assert plan.determined[-1] == plan.target


@pytest.mark.parametrize("case", [c for c in MODEL_CASES if c[0] in ("strauss", "ggx")],
                         ids=["strauss", "ggx"])
def test_every_model_plans(case):
    name, params, _ = case
    plan = pf.plan(_patch_scene(half_angle=50.0), pf.hemisphere(12), prior=params,
                   images=3, model=name)
    assert len(plan.chosen) == 3 and np.all(np.isfinite(plan.scores))


def _write_scene(tmp_path):
    scene = _patch_scene(size=16, half_angle=50.0)
    return pf.save_dataset(tmp_path / "scene", scene, [np.zeros((16, 16, 3))],
                           files=["x.npy"])


def test_cli_plan_writes_a_scene_ready_for_capture(tmp_path):
    path = _write_scene(tmp_path)
    prior = tmp_path / "prior.json"
    prior.write_text(json.dumps(pf.get_model("phong").to_dict(GLOSSY)))
    out = tmp_path / "plan"
    assert main(["plan", str(path), "--candidates", "hemisphere:20", "--images", "3",
                 "--target", "h,rs", "--prior", str(prior), "--noise", "0.01", "--out",
                 str(out)]) == 0
    scene = json.loads((out / "scene.json").read_text())
    assert len(scene["lights"]) == 3 and [e["lights"] for e in scene["images"]] == [[0], [1],
                                                                                   [2]]
    assert (out / "gbuffer.npz").is_file() and (out / "plan.png").is_file()
    doc = json.loads((out / "plan.json").read_text())
    assert len(doc["after_each_image"]) == 3


@pytest.mark.parametrize("options, field", [
    (["--candidates", "hemisphere:0"], "candidates"),
    (["--candidates", "hemisphere:5", "--images", "6"], "images"),
    (["--target", "q"], "target"),
    (["--candidates", "sphere:5"], "candidates"),
])
def test_cli_plan_bad_input_is_exit_2(options, field, tmp_path, capsys):
    path = _write_scene(tmp_path)
    prior = tmp_path / "prior.json"
    prior.write_text(json.dumps(pf.get_model("phong").to_dict(GLOSSY)))
    args = {"--candidates": "hemisphere:8", "--images": "2", "--prior": str(prior)}
    for key, value in zip(options[::2], options[1::2]):
        args[key] = value
    flat = [x for pair in args.items() for x in pair]
    assert main(["plan", str(path), *flat, "--out", str(tmp_path / "o")]) == 2
    assert field in capsys.readouterr().err


def test_a_prior_out_of_range_is_exit_2(tmp_path, capsys):
    path = _write_scene(tmp_path)
    prior = tmp_path / "prior.json"
    bad = pf.get_model("ggx").to_dict(MODEL_CASES[4][1])
    bad["roughness"] = 1.5
    prior.write_text(json.dumps(bad))
    assert main(["plan", str(path), "--candidates", "hemisphere:8", "--images", "2",
                 "--prior", str(prior), "--out", str(tmp_path / "o")]) == 2
    assert "roughness" in capsys.readouterr().err


def test_prior_samples_are_a_latin_hypercube_across_the_ranges():
    samples = pf.prior_samples(GLOSSY, {"h": [10, 160], "rs": [0.2, 0.6]}, 8, seed=3)
    assert len(samples) == 8
    h = np.array([s.h for s in samples], float)
    rs = np.array([np.asarray(s.rs) for s in samples])
    # Each of 8 equal strata holds one sample: of log h for the exponent, of each channel
    # of rs uniformly.
    assert sorted(np.floor(8 * np.log(h / 10) / np.log(16)).astype(int)) == list(range(8))
    for channel in range(3):
        strata = np.floor(8 * (rs[:, channel] - 0.2) / 0.4).astype(int)
        assert sorted(strata) == list(range(8))
    # What the ranges leave out is the base material's.
    for s in samples:
        assert np.array_equal(np.asarray(s.rd), np.asarray(GLOSSY.rd))
        assert np.array_equal(np.asarray(s.IL), np.asarray(GLOSSY.IL))
    again = pf.prior_samples(GLOSSY, {"h": [10, 160], "rs": [0.2, 0.6]}, 8, seed=3)
    assert [s.h for s in again] == [s.h for s in samples]


@pytest.mark.parametrize("ranges, count, field", [
    ({"q": [0, 1]}, 4, "ranges.q"),
    ({"IL": [0, 1]}, 4, "ranges.IL"),
    ({"h": [0.5, 10]}, 4, "ranges.h"),
    ({"rs": [0.6, 0.2]}, 4, "ranges.rs"),
    ({"rs": [[0, 1], [0, 1]]}, 4, "ranges.rs"),
    ({"h": [10, 20]}, 0, "samples"),
])
def test_bad_prior_ranges_are_refused_by_field(ranges, count, field):
    with pytest.raises(pf.InputError) as caught:
        pf.prior_samples(GLOSSY, ranges, count)
    assert caught.value.field.endswith(field)


def test_a_unit_range_beyond_1_is_refused():
    base = MODEL_CASES[4][1]  # a GGX material
    with pytest.raises(pf.InputError, match=r"\[0, 1\]"):
        pf.prior_samples(base, {"roughness": [0.2, 1.5]}, 4)


def test_cli_plans_point_lights_across_a_prior_range(tmp_path):
    path = _write_scene(tmp_path)
    prior = tmp_path / "prior.json"
    prior.write_text(json.dumps({**pf.get_model("phong").to_dict(GLOSSY),
                                 "ranges": {"h": [20, 120]}, "samples": 3}))
    out = tmp_path / "plan"
    assert main(["plan", str(path), "--candidates", "points:12:4", "--images", "2",
                 "--target", "h", "--prior", str(prior), "--out", str(out), "--quiet"]) == 0
    scene = json.loads((out / "scene.json").read_text())
    dataset = pf.load_dataset(path)
    mask = np.asarray(dataset.scene.gbuffer.mask)
    centre = np.asarray(dataset.scene.gbuffer.position)[mask].mean(axis=0)
    for light in scene["lights"]:
        assert light["type"] == "point"
        assert abs(np.linalg.norm(np.subtract(light["position"], centre)) - 4) < 1e-9
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({**pf.get_model("phong").to_dict(GLOSSY),
                               "ranges": {"h": [0.1, 5]}}))
    assert main(["plan", str(path), "--candidates", "points:12:4", "--images", "2",
                 "--prior", str(bad), "--out", str(tmp_path / "o")]) == 2
