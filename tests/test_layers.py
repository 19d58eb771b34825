"""The package's layers import downward only: the core (flat in `phongfit/`) never imports a
model, the models never import the fit, the fit never imports I/O, planning or the CLI, and so
on up (README, "Layout"). Checked on the source, lazy imports inside functions included."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).parent.parent / "phongfit"
LAYERS = {"core": 0, "models": 1, "fitting": 2, "planning": 3, "io": 3, "importers": 4,
          "_cli": 5}


def _layer(parts: list[str]) -> str:
    """The layer of a module given by its path inside `phongfit` (`["fitting", "_fit"]`)."""
    return parts[0] if len(parts) > 1 and parts[0] in LAYERS else "core"


def _imports(path: Path):
    """`(line, target module parts inside phongfit)` for each relative import of `path`."""
    here = list(path.relative_to(ROOT).with_suffix("").parts)
    package = here[:-1]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level:
            base = package[:len(package) - (node.level - 1)]
            module = base + (node.module.split(".") if node.module else [])
            names = [[*module, a.name] for a in node.names] if not node.module else [module]
            for target in names:
                yield node.lineno, target


def _violations():
    out = []
    for path in sorted(ROOT.rglob("*.py")):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts in (["__init__"], ["__main__"]):
            continue  # the flat re-exporting API and the entry point sit above every layer
        mine = _layer(parts)
        for line, target in _imports(path):
            theirs = _layer(target) if target and target[0] != "__init__" else "core"
            if theirs != mine and LAYERS[theirs] >= LAYERS[mine]:
                out.append(f"{path.relative_to(ROOT)}:{line} ({mine}) imports "
                           f"{'.'.join(target)} ({theirs})")
    return out


def test_layers_import_downward_only():
    assert _violations() == []


def test_the_check_sees_an_upward_import(tmp_path, monkeypatch):
    fake = tmp_path / "phongfit"
    (fake / "fitting").mkdir(parents=True)
    (fake / "_scene.py").write_text("from .fitting._fit import fit\n")
    (fake / "fitting" / "_fit.py").write_text("from .._scene import Scene\n")
    monkeypatch.setattr(__import__(__name__), "ROOT", fake)
    assert _violations() == ["_scene.py:1 (core) imports fitting._fit (fitting)"]


@pytest.mark.parametrize("path", sorted(p.relative_to(ROOT) for p in ROOT.rglob("*.py")),
                         ids=str)
def test_modules_stay_under_400_lines(path):
    assert len((ROOT / path).read_text().splitlines()) <= 400
