"""Fits across machines: `phongfit fit --distributed` with two processes on localhost (CPU
collectives) gives the single-process fit; missing or misnumbered processes and unreadable
images are errors that name them, in every process, instead of a hang or an abort."""

import json
import os
import socket
import subprocess
import sys

import numpy as np
import pytest

import data_synth as ds
from phongfit._cli import main


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _start(dataset, out, process_id, port, *extra, timeout="60"):
    command = [sys.executable, "-m", "phongfit", "fit", str(dataset), "--out", str(out),
               "--distributed", "--coordinator", f"localhost:{port}", "--num-processes", "2",
               "--process-id", str(process_id), "--distributed-timeout", timeout, *extra]
    env = {**os.environ, "PHONGFIT_CACHE": "", "XLA_FLAGS": ""}
    return subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env)


def _both(dataset, tmp_path, *extra):
    port = _free_port()
    runs = [_start(dataset, tmp_path / f"result{i}.json", i, port, *extra) for i in (0, 1)]
    outputs = [run.communicate(timeout=300) for run in runs]
    return [run.returncode for run in runs], outputs


def _vector(doc) -> np.ndarray:
    values = [np.ravel(v) for k, v in sorted(doc["params"].items()) if k != "model"]
    return np.concatenate(values).astype(float)


@pytest.fixture(scope="module")
def stereo(tmp_path_factory):
    # Five images, one light each: image i is decoded by process i mod 2.
    return ds.write_dataset(tmp_path_factory.mktemp("d") / "stereo", size=24, num_lights=5,
                            capture="stereo", noise=0.003, seed=1)


@pytest.mark.slow  # about 20 s on 2 cores: three processes, each compiling the fit
def test_two_processes_give_the_single_process_fit(stereo, tmp_path):
    assert main(["fit", str(stereo), "--out", str(tmp_path / "single.json"), "--quiet"]) == 0
    codes, outputs = _both(stereo, tmp_path)
    assert codes == [0, 0], outputs
    assert not (tmp_path / "result1.json").exists()  # only process 0 writes
    single = json.loads((tmp_path / "single.json").read_text())
    shared = json.loads((tmp_path / "result0.json").read_text())
    assert (shared["processes"], shared["devices"]) == (2, 2)
    assert (single["processes"], single["devices"]) == (1, 1)
    a, b = _vector(single), _vector(shared)
    assert np.max(np.abs(a - b) / np.maximum(np.abs(a), 1e-3)) < 1e-10
    assert "distributed fit: 2 processes" in outputs[0][1]


def test_an_unreadable_image_is_named_in_every_process(stereo, tmp_path):
    broken = tmp_path / "broken"
    ds.write_dataset(broken, size=24, num_lights=5, capture="stereo", seed=1)
    (broken / "image_003.png").write_bytes(b"not a png")  # process 1's share
    codes, outputs = _both(broken, tmp_path)
    assert codes == [2, 2], outputs
    assert "image_003.png" in outputs[1][1]
    assert "process 1 could not read its share of the images" in outputs[0][1]
    assert not (tmp_path / "result0.json").exists()


def test_a_missing_process_is_an_error_not_a_hang(stereo, tmp_path, capsys):
    port = _free_port()
    common = ["fit", str(stereo), "--out", str(tmp_path / "r.json"), "--distributed",
              "--coordinator", f"localhost:{port}", "--num-processes", "2",
              "--distributed-timeout", "1"]
    assert main([*common, "--process-id", "0"]) == 2
    assert "process(es) 1 did not reach the coordinator" in capsys.readouterr().err
    assert main([*common, "--process-id", "1"]) == 2
    assert "no coordinator answered" in capsys.readouterr().err
    assert not (tmp_path / "r.json").exists()


def test_processes_that_disagree_on_the_count_are_refused(stereo, tmp_path):
    port = _free_port()
    first = _start(stereo, tmp_path / "a.json", 0, port, timeout="20")
    command = [sys.executable, "-m", "phongfit", "fit", str(stereo), "--out",
               str(tmp_path / "b.json"), "--distributed", "--coordinator",
               f"localhost:{port}", "--num-processes", "3", "--process-id", "1",
               "--distributed-timeout", "20"]
    second = subprocess.run(command, capture_output=True, text=True, timeout=120)
    err = first.communicate(timeout=120)[1]
    assert (first.returncode, second.returncode) == (2, 2)
    assert "process 1 was started with 3 processes, process 0 with 2" in err
    assert "refused this process" in second.stderr


@pytest.mark.parametrize("options, field", [
    (["--coordinator", "localhost"], "coordinator"),
    (["--coordinator", "localhost:99999"], "coordinator"),
    (["--coordinator", "localhost:1234", "--num-processes", "2"], "distributed"),
    (["--coordinator", "localhost:1234", "--num-processes", "2", "--process-id", "2"],
     "process_id"),
    (["--coordinator", "localhost:1234", "--num-processes", "0", "--process-id", "0"],
     "num_processes"),
    (["--plot", "x.png"], "--distributed"),
    (["--devices", "1"], "--distributed"),
])
def test_bad_distributed_options_exit_2(stereo, tmp_path, capsys, options, field):
    if field in ("coordinator", "distributed", "process_id", "num_processes") and \
            "--coordinator" in options and len(options) == 2:
        options = [*options, "--num-processes", "2", "--process-id", "0"]
    code = main(["fit", str(stereo), "--out", str(tmp_path / "r.json"), "--distributed",
                 *options])
    assert code == 2
    assert f"field '{field}'" in capsys.readouterr().err
    assert not (tmp_path / "r.json").exists()
