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


def _two_view_scene(half_angle=20.0, size=24):
    """The patch of `_patch_scene` seen from +z (view 0) and from 30 degrees above the
    horizon toward +x (view 1), both distant, in one multi-view scene."""
    patch = _patch_scene(size, half_angle).gbuffer
    tilted = [np.cos(np.radians(30)), 0.0, np.sin(np.radians(30))]
    return pf.Scene.from_views([(pf.DistantCamera([0, 0, 1]), patch),
                                (pf.DistantCamera(tilted), patch)],
                               [pf.DirectionalLight([0, 0, 1])])


def _halfway_elevation_off(light, view) -> float:
    half = np.add(light, view) / np.linalg.norm(np.add(light, view))
    return float(np.degrees(np.arccos(half[2])))


def test_the_planner_picks_the_view_and_light_that_put_the_highlight_on_the_patch():
    """Of 2 views x 16 lights, a narrow highlight falls on the patch only for view 0 with
    the 8 high lights, and for view 1 with the one low light opposite it: 9 of 32 pairs.
    Asked for h and rs, every pick is one of them (half-vector within 20 degrees of +z)."""
    scene = _two_view_scene()
    candidates = pf.ring(8, 75.0) + pf.ring(8, 15.0)
    plan = pf.plan(scene, candidates, prior=GLOSSY, images=3, target=["h", "rs"])
    viewers = [np.asarray(scene.single_view(v).camera.view_dir) for v in range(2)]
    assert len(plan.views) == 3
    for c, v in zip(plan.chosen, plan.views):
        assert _halfway_elevation_off(np.asarray(candidates[c].direction), viewers[v]) < 20, \
            (c, v)
    # Restricted to view 1, only its one low light opposite shows the highlight.
    only = pf.plan(scene, candidates, prior=GLOSSY, images=1, target=["h", "rs"], views=[1])
    opposite = 8 + int(np.argmin([np.asarray(li.direction)[0] for li in candidates[8:]]))
    assert only.views == (1,) and only.chosen == (opposite,)  # ring(8, 15)'s toward -x


def test_a_multi_view_plan_predicts_the_cramer_rao_bound_of_its_design():
    scene = _two_view_scene(half_angle=60.0, size=16)
    candidates = pf.hemisphere(12)
    plan = pf.plan(scene, candidates, prior=GLOSSY, images=4, noise=0.02)
    lights = [candidates[c] for c in plan.chosen]
    design = pf.Scene(scene.camera, lights, scene.gbuffer, scene.views)
    mask = np.zeros((4, *scene.gbuffer.shape), bool)
    for i, v in enumerate(plan.views):
        mask[i] = scene.lift(np.ones((*scene.view_shape(v), 1)), v)[..., 0] == 1
    params = pf.PhongParams(GLOSSY.ra, GLOSSY.rd, GLOSSY.rs, GLOSSY.h, GLOSSY.Ia,
                            [[1.0] * 3] * 4)
    bound = pf.cramer_rao_bound(design, params, sigma=0.02, lights=[[0], [1], [2], [3]],
                                known={"Ia": 0.3, "IL": [[1.0] * 3] * 4}, mask=mask)
    names = pf.get_model("phong").names(4)
    expected = {n: np.sqrt(bound[i, i]) for i, n in enumerate(names) if bound[i, i] > 0}
    predicted = dict(zip(plan.names, plan.stderr[-1]))
    assert set(predicted) == set(expected)
    for name in expected:
        assert predicted[name] == pytest.approx(expected[name], rel=1e-8), name
    # One view named: the plan of that view as a scene of its own.
    one = pf.plan(scene, candidates, prior=GLOSSY, images=3, noise=0.02, views=[1])
    alone = pf.plan(scene.single_view(1), candidates, prior=GLOSSY, images=3, noise=0.02)
    assert one.views == (1, 1, 1) and one.chosen == alone.chosen
    np.testing.assert_allclose(one.stderr, alone.stderr, rtol=1e-10)


@pytest.mark.parametrize("views, images, field", [([2], 1, "views"), ([0, 0], 1, "views"),
                                                  ([], 1, "views"), (None, 25, "images")])
def test_bad_views_are_refused(views, images, field):
    with pytest.raises(pf.InputError) as caught:
        pf.plan(_two_view_scene(size=8), pf.hemisphere(12), prior=GLOSSY, images=images,
                views=views)
    assert caught.value.field == field


def test_cli_plans_views_of_a_multi_view_dataset_with_shadows(tmp_path, capsys):
    """A multi-view dataset whose G-buffer has visibility for its own lights: the plan
    writes one G-buffer per view (without that visibility) and a view per image, and the
    folder, once its images are captured, loads as a dataset."""
    scene = _two_view_scene(half_angle=50.0, size=12)
    g = scene.gbuffer
    shadowed = pf.Scene(scene.camera, scene.lights,
                        pf.GBuffer(g.position, g.normal, g.mask,
                                   np.full((*g.shape, 1), 0.5)), scene.views)
    path = pf.save_dataset(tmp_path / "views", shadowed, [np.zeros((12, 12, 3))] * 2,
                           files=["a.npy", "b.npy"], views=[0, 1])
    prior = tmp_path / "prior.json"
    prior.write_text(json.dumps(pf.get_model("phong").to_dict(GLOSSY)))
    out = tmp_path / "plan"
    assert main(["plan", str(path), "--candidates", "hemisphere:10", "--images", "3",
                 "--target", "h,rs", "--prior", str(prior), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    doc = json.loads((out / "scene.json").read_text())
    planned = json.loads((out / "plan.json").read_text())
    assert [e["view"] for e in doc["images"]] == planned["views"]
    assert printed.count("view ") == 3 and len(doc["views"]) == 2
    for v in range(2):
        assert "visibility" not in np.load(out / f"view_{v:03d}.npz")
    for entry in doc["images"]:
        pf.write_image(out / entry["file"], np.zeros((12, 12, 3)))
    captured = pf.load_dataset(out)
    assert captured.scene.views == scene.views and len(captured.images) == 3
    assert main(["plan", str(path), "--candidates", "hemisphere:10", "--images", "1",
                 "--views", "0,7", "--prior", str(prior), "--out", str(tmp_path / "o")]) == 2
    assert "views" in capsys.readouterr().err
