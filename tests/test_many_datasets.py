"""`phongfit fit D1 D2 ... --out-dir R`: many datasets in one process."""

import json

import data_synth as ds
from phongfit._cli import main


def test_three_good_and_one_broken_dataset(tmp_path, capsys):
    folders = []
    for seed in range(3):
        folders.append(ds.write_dataset(tmp_path / f"good{seed}", size=16, seed=seed,
                                        file_format="npy"))
    broken = ds.write_dataset(tmp_path / "broken", size=16, seed=5, file_format="npy")
    (broken / "scene.json").write_text("{not json")
    out = tmp_path / "results"
    code = main(["fit", *map(str, folders[:2]), str(broken), str(folders[2]), "--out-dir",
                 str(out), "--quiet"])
    printed = capsys.readouterr().out
    assert code == 2
    assert sorted(p.name for p in out.iterdir()) == ["good0.json", "good1.json", "good2.json"]
    for seed in range(3):
        truth = json.loads((folders[seed] / "truth.json").read_text())
        fitted = json.loads((out / f"good{seed}.json").read_text())["params"]
        assert abs(fitted["h"] - truth["h"]) < 1e-6 * truth["h"]
    errors = [line for line in printed.splitlines() if "error:" in line]
    assert len(errors) == 1 and "broken" in errors[0] and "scene.json" in errors[0]
    assert "3 of 4 fitted" in printed and "1 with bad input (exit 2)" in printed


def test_a_quoted_wildcard_names_the_datasets(tmp_path, capsys):
    for seed in range(2):
        ds.write_dataset(tmp_path / f"d{seed}", size=16, seed=seed, file_format="npy")
    out = tmp_path / "r"
    assert main(["fit", str(tmp_path / "d*"), "--out-dir", str(out), "--quiet"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["d0.json", "d1.json"]
    assert main(["fit", str(tmp_path / "none*"), "--out-dir", str(out)]) == 2
    assert main(["fit", str(tmp_path / "d0"), str(tmp_path / "d1"), "--out",
                 str(tmp_path / "x.json")]) == 2
