"""The bad inputs tried, and what `phongfit fit` made of each: exit code and message.

Every case starts from a valid synthetic dataset and breaks one thing (the cases of the test
suite's `BAD` table, plus a few more). The CLI must answer each with exit code 2 and a message
naming the file and the field, never a traceback. Writes experiments/results/06_bad_inputs.md.

Run: `python experiments/06_bad_inputs.py` (under a minute).
"""

import contextlib
import io
import shutil
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _results import publish  # noqa: E402

sys.path.insert(0, str(Path(__file__).parents[1] / "tests"))

from test_dataset import BAD, _edit_scene  # noqa: E402

import data_synth as ds  # noqa: E402
from phongfit._cli import main as cli  # noqa: E402

EXTRA = {
    "unknown light type": (lambda p: _scene(p, '"type": "point"', '"type": "spot"'), ""),
    "known IL of the wrong length": (_edit_scene(lambda d: d["known"].update(IL=[1.0])), ""),
    "h known below 1": (_edit_scene(lambda d: d["known"].update(h=0.5)), ""),
    "camera with both eye and view_dir": (_edit_scene(lambda d: d["camera"].update(
        view_dir=[0, 0, 1])), ""),
    "image of another size": (lambda p: _replace_image(p), ""),
    "dataset folder missing": (lambda p: shutil.rmtree(p), ""),
}


def _scene(path, old, new):
    text = (path / "scene.json").read_text().replace(old, new, 1)
    (path / "scene.json").write_text(text)


def _replace_image(path):
    import numpy as np

    import phongfit as pf

    pf.write_image(path / "image_000.png", np.zeros((5, 7, 3)), bits=16)


def main() -> None:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        good = ds.write_dataset(Path(tmp) / "good", "sphere", size=24, seed=3)
        for name, (edit, _) in {**BAD, **EXTRA}.items():
            bad = Path(tmp) / "bad"
            shutil.rmtree(bad, ignore_errors=True)
            shutil.copytree(good, bad)
            edit(bad)
            err = io.StringIO()
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                code = cli(["fit", str(bad), "--quiet", "--out", str(Path(tmp) / "r.json")])
            message = err.getvalue().strip().replace(str(bad), "DATASET").replace("|", "/")
            rows.append((name, code, message.splitlines()[0] if message else ""))
    lines = ["# Bad inputs and what `phongfit fit` answered", "",
             "| input | exit code | message |", "|---|---|---|"]
    lines += [f"| {name} | {code} | {message} |" for name, code, message in rows]
    publish("06_bad_inputs", lines)


if __name__ == "__main__":
    main()
