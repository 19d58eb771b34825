"""`--known` on the command line: merged entry by entry into the dataset's known values, and
every malformed entry refused with exit code 2 and a message."""

import json

import numpy as np
import pytest

import data_synth as ds
import phongfit as pf
from phongfit._cli import main
from phongfit._known import merge_known


def test_merge_replaces_only_the_lights_named():
    base = {"Ia": 0.3, "IL": [[0.7, 0.7, 0.7], None, [0.2, 0.2, 0.2]]}
    merged = merge_known(base, {"IL": {1: 0.5}, "h": 20.0})
    assert merged == {"Ia": 0.3, "IL": {0: [0.7, 0.7, 0.7], 1: 0.5, 2: [0.2, 0.2, 0.2]},
                      "h": 20.0}
    assert merge_known(base, {"IL": [None, 0.5, None]})["IL"] == [None, 0.5, None]
    assert merge_known(base, {"Ia": 1.0})["Ia"] == 1.0
    assert base["IL"][1] is None  # the base is not modified


@pytest.fixture(scope="module")
def stereo(tmp_path_factory):
    out = tmp_path_factory.mktemp("known") / "d"
    return ds.write_dataset(out, "sphere", size=24, num_lights=2, capture="stereo", seed=2,
                            material="satin")


def test_known_light_entry_keeps_the_datasets_other_lights(stereo, tmp_path):
    truth = pf.load_dataset(stereo).truth
    il1 = np.asarray(truth.IL[1]).tolist()
    out = tmp_path / "r.json"
    code = main(["fit", str(stereo), "--quiet", "--out", str(out),
                 "--known", f"IL[1]={json.dumps(il1)}"])
    assert code == 0
    doc = json.loads(out.read_text())
    assert doc["stderr"]["IL"] == [[0, 0, 0], [0, 0, 0]]  # IL[0] from the dataset, IL[1] given
    assert doc["params"]["IL"][1] == pytest.approx(il1)
    assert doc["params"]["IL"][0] == pytest.approx(np.asarray(truth.IL[0]).tolist())


@pytest.mark.parametrize("entry", ["IL[x]=1", "IL[]=1", "IL[7]=1", "IL[-1]=1", "h", "h=abc",
                                   "h=0.5", "foo=1", "=1", "IL[1]=[1,2]", "IL=[1]",
                                   "ra=-0.1"])
def test_malformed_known_is_exit_2_with_a_message(stereo, tmp_path, capsys, entry):
    out = tmp_path / "r.json"
    assert main(["fit", str(stereo), "--quiet", "--out", str(out), "--known", entry]) == 2
    err = capsys.readouterr().err
    assert err.startswith("phongfit: error:") and "Traceback" not in err
    assert "known" in err
    assert not out.exists()


@pytest.mark.parametrize("flags", [["--solver", "bfgs"], ["--solver", "dogleg"],
                                   ["--solver", "gauss-newton"], ["--float32"]])
def test_cli_solvers_and_float32_recover_the_truth(flags, tmp_path):
    """Each --solver, and --float32 (a global flag, before the command), end at the truth of
    a noise-free dataset."""
    import json

    data = tmp_path / "d"
    assert main(["synth", "sphere", "--size", "24", "--lights", "2", "--format", "exr",
                 "--seed", "3", "--out", str(data)]) == 0
    out = tmp_path / "r.json"
    before = [f for f in flags if f == "--float32"]
    after = [f for f in flags if f != "--float32"]
    command = [*before, "fit", str(data), "--quiet", "--out", str(out), *after]
    if before:  # --float32 switches JAX's precision for the whole process: run it alone
        import subprocess
        import sys

        code = subprocess.run([sys.executable, "-m", "phongfit", *command], timeout=300,
                              capture_output=True).returncode
    else:
        code = main(command)
    doc = json.loads(out.read_text())
    truth = json.loads((data / "truth.json").read_text())
    tolerance = 1e-3 if before else 1e-6
    assert code == 0 and doc["converged"], doc["warnings"]
    for key in ("rd", "rs", "h"):
        np.testing.assert_allclose(doc["params"][key], truth[key], rtol=tolerance)
