"""Export of fitted materials to glTF 2.0 and Mitsuba 3."""

import json

import numpy as np
import pytest
from helpers import MODEL_CASES, MODEL_LIGHTS, scene

import phongfit as pf
from phongfit._cli import main

GGX_CASE = dict((case[0], case) for case in MODEL_CASES)["ggx"]


def test_a_ggx_fit_exported_to_gltf_and_read_back_gives_the_same_parameters(tmp_path):
    name, truth, known = GGX_CASE
    sc = scene(size=20)
    images = [np.asarray(pf.render(truth, sc, lights=on)) for on in MODEL_LIGHTS]
    path = pf.save_dataset(tmp_path / "d", sc, images, lights=list(MODEL_LIGHTS),
                           files=[f"i{k}.exr" for k in range(len(images))], known=known)
    result = tmp_path / "r.json"
    assert main(["fit", str(path), "--model", "ggx", "--quiet", "--out", str(result)]) == 0
    out = tmp_path / "m.gltf"
    assert main(["export", str(result), "--to", "gltf", "--out", str(out), "--quiet"]) == 0
    doc = json.loads(out.read_text())
    assert doc["asset"]["version"] == "2.0" and len(doc["materials"]) == 1
    back = pf.read_gltf_material(doc["materials"][0])
    fitted = json.loads(result.read_text())["params"]
    for key in ("base_color", "roughness", "metallic"):
        np.testing.assert_allclose(back[key], fitted[key], rtol=1e-15)
        np.testing.assert_allclose(back[key], np.asarray(getattr(truth, key)), rtol=1e-6)


def test_mitsuba_snippet_holds_the_ggx_values():
    _, truth, _ = GGX_CASE
    xml = pf.export_material(truth, "ggx", "mitsuba")
    assert '<bsdf type="principled"' in xml
    assert f'name="roughness" value="{float(truth.roughness):.9g}"' in xml
    assert f'name="metallic" value="{float(truth.metallic):.9g}"' in xml


@pytest.mark.slow  # heavy; a GGX result's export round trip is in the default run
def test_a_ggx_lobe_given_as_another_model_is_matched_exactly_and_a_phong_lobe_says_its_error():
    """The least-squares match recovers GGX parameters from GGX's own images (so it fits the
    lobe, not something else); a Phong lobe, which GGX cannot make exactly, reports a
    non-zero error."""
    from phongfit.io._export import as_ggx

    _, truth, _ = GGX_CASE
    matched, error = as_ggx(truth, "ggx", match=True)
    assert error < 1e-7
    for key in ("base_color", "roughness", "metallic"):
        np.testing.assert_allclose(getattr(matched, key), getattr(truth, key), rtol=1e-6)
    phong = pf.PhongParams(0.1, [0.6, 0.4, 0.3], 0.3, 40.0, 0.2, [1.0])
    entry = pf.export_material(phong, "phong", "gltf")
    info = entry["extras"]["phongfit"]
    assert info["model"] == "phong" and 0 < info["match_relative_rmse"] < 0.5
    factor = entry["pbrMetallicRoughness"]
    assert 0 < factor["roughnessFactor"] < 0.6  # a glossy lobe, h = 40


def test_export_refuses_an_unknown_format_and_a_missing_file(tmp_path, capsys):
    with pytest.raises(pf.InputError):
        pf.export_material(GGX_CASE[1], "ggx", "usd")
    assert main(["export", str(tmp_path / "none.json"), "--to", "gltf"]) == 2
    assert "does not exist" in capsys.readouterr().err
