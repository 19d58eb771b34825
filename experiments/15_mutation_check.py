"""Mutation check: the share of small wrong changes to phongfit's core modules that the tests
catch.

A small in-repository mutator (mutmut and cosmic-ray rewrite the whole package and run the
whole suite per mutant: hours here). For each module of `TARGETS`, every mutant is one change
at one place of the module's syntax tree: an arithmetic operator swapped (+ and -, * and /,
** to *), a comparison (< and <=, > and >=, == and !=), `and`/`or`, a numeric constant c
changed to c + 1 (an exponent, a threshold, a weight), or a unary minus dropped. Docstrings
and the module's imports are left alone. At most `PER_MODULE` mutants per module, spread
evenly over the file.

Each mutant is written into a clone of the repository (never the working tree), and the
module's own tests (`TARGETS`, a few files of the default suite) run in a fresh process with
the clone first on the path. A mutant is killed when they fail or run past `TIMEOUT`.
Survivors are listed with the change; `REASONS` says, for those reviewed, why the tests
cannot tell (an equivalent mutant) or that a test is missing.

Writes experiments/results/15_mutation_check.md.
Run: `python experiments/15_mutation_check.py` (an hour or more on 2 cores: a surviving
mutant runs its tests to the end); `--only MODULE ...` checks those modules alone and writes
`15_mutation_check_STEM.md` (STEM: the first module's name); after a review,
`python experiments/15_mutation_check.py --annotate` fills the survivors' reasons from
`REASONS` into that file without running again.
"""

import ast
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _results import publish  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
_IDENTIFY_TESTS = [
    "tests/test_protocol.py::test_gauged_null_directions_leave_nothing_undetermined_at_"
    "float32_rounding",
    "tests/test_protocol.py::test_identifiability_report_names_what_one_image_with_"
    "nothing_known_leaves_open",
    "tests/test_protocol.py::test_a_weak_direction_below_float32_resolution_is_said_to_be_"
    "unresolved"]
_JACOBIAN_TESTS = ["tests/test_protocol.py::test_normal_equations_match_the_dense_jacobian"]
TARGETS = {
    "phongfit/_srgb.py": ["tests/test_dataset.py"],
    "phongfit/_geometry.py": ["tests/test_render.py", "tests/test_shading.py",
                              "tests/test_fit.py", *_JACOBIAN_TESTS],
    "phongfit/models/_phong.py": ["tests/test_render.py", "tests/test_shading.py",
                                  "tests/test_models.py", "tests/test_fit.py",
                                  *_IDENTIFY_TESTS, *_JACOBIAN_TESTS],
    "phongfit/_stats.py": ["tests/test_fit.py", *_JACOBIAN_TESTS,
                           "tests/test_protocol.py::test_the_phong_statistics_hold_one_block_"
                           "of_features"],
    "phongfit/fitting/_identify.py": ["tests/test_identify.py", "tests/test_fit.py",
                                      *_IDENTIFY_TESTS],
}
PER_MODULE = 20
TIMEOUT = 600  # s per mutant's tests
# Survivors reviewed by hand: (module, line, change) -> why the tests cannot tell.
_EQUIVALENT = "equivalent: "
_PADDING = _EQUIVALENT + "padding rows carry weight 0 in every sum of the fit"
_UNIT_GAUGE = (_EQUIVALENT + "every gauge the models make has direction +1 or -1 at "
               "the entry it fixes, so dividing by it and multiplying by it agree")
REASONS: dict[tuple[str, int, str], str] = {
    ("phongfit/models/_phong.py", 75, "And -> Or"):
        _EQUIVALENT + "the extra candidates (an IL gauge where some IL, or both rd and rs, "
        "are known) are not null directions there, and `analyse` keeps only the candidates "
        "that are",
    ("phongfit/_srgb.py", 9, "LtE -> Lt"):
        _EQUIVALENT + "the two branches meet at 0.04045 (both give 0.0031308), and no 8- or "
        "16-bit code is exactly 0.04045",
    ("phongfit/_srgb.py", 15, "LtE -> Lt"):
        _EQUIVALENT + "the two branches meet at 0.0031308 (both give 0.04045)",
    ("phongfit/_geometry.py", 64, "constant 0 -> 1"):
        _EQUIVALENT + "log_base is read only where spec_weight > 0 (the specular factor is "
        "spec_weight * exp(h log_base), and the start's highlight ranking is gated the same)",
    ("phongfit/_geometry.py", 87, "constant 0 -> 1"):
        _PADDING,
    ("phongfit/fitting/_identify.py", 112, "Gt -> GtE"):
        _EQUIVALENT + "differs only for a singular value of exactly 0.5",
    ("phongfit/fitting/_identify.py", 139, "Div -> Mult"):
        _UNIT_GAUGE,
    # Reviewed after the run at 4966438 (its lines):
    ("phongfit/_geometry.py", 60, "Gt -> GtE"):
        _EQUIVALENT + "differs only where R.V is exactly 0, where exp(h log R.V) is 0 "
        "either way",
    ("phongfit/_geometry.py", 88, "constant 0 -> 1"):
        _PADDING,
    ("phongfit/_geometry.py", 73, "constant 0 -> 1"):
        _EQUIVALENT + "above 64 pixels (the only case that reaches it) bit_length - 3 is at "
        "least 4",
    ("phongfit/_geometry.py", 73, "Sub -> Add"):
        _EQUIVALENT + "count + 1 for count - 1 moves a bucket boundary at powers of two only; "
        "the sizes stay within the tested bound (at most a fifth padding)",
    ("phongfit/models/_phong.py", 74, "And -> Or"):
        _EQUIVALENT + "analyse keeps only candidates that are null directions at the "
        "solution, so offering more candidates changes nothing",
    ("phongfit/fitting/_identify.py", 24, "constant 0.001 -> 1.001"):
        "missing test: the tests' parameters lie within two orders of magnitude, where the "
        "scaled and the (mostly) unscaled null spaces agree; a fit whose parameters differ "
        "in scale by far more would tell",
    ("phongfit/fitting/_identify.py", 37, "constant 0.001 -> 1.001"):
        "not in this module's tests (a float32 tolerance of 1.001 makes every direction "
        "null; the float32 fits of tests/test_protocol.py's shared fixture are outside the "
        "list, and were not run against it)",
    ("phongfit/fitting/_identify.py", 105, "Div -> Mult"):
        "missing test: a direction below float64's cut by less than tol^2 would tell; the "
        "weak-direction test (checked by hand) passes with it",
    ("phongfit/fitting/_identify.py", 128, "Gt -> GtE"):
        _EQUIVALENT + "differs only for a strength of exactly 1e-7 of the largest",
    ("phongfit/fitting/_identify.py", 128, "Mult -> Div"):
        "missing test: the weak-direction test's largest singular value is 1, where "
        "multiplying and dividing by it agree (checked by hand)",
    ("phongfit/fitting/_identify.py", 170, "Div -> Mult"):
        _UNIT_GAUGE,
    ("phongfit/fitting/_identify.py", 189, "unary minus dropped"):
        _EQUIVALENT + "a name split once at its last dot has two parts: [1] is [-1]",
    ("phongfit/fitting/_identify.py", 189, "constant 1 -> 2"):
        _EQUIVALENT + "a parameter name has one dot, so splitting at most once or twice "
        "agrees",
    ("phongfit/fitting/_identify.py", 71, "LtE -> Lt"):
        _EQUIVALENT + "differs only for a singular value of exactly tol times the largest "
        "(and for an all-zero J^T J both call every direction null)",
    ("phongfit/fitting/_identify.py", 108, "Gt -> GtE"):
        _EQUIVALENT + "differs only for a component of exactly 1e-9",
    ("phongfit/fitting/_identify.py", 71, "constant 0 -> 1"):
        "missing test: the cut relative to the second singular value instead of the first "
        "is a little lower; no test has a direction between the two cuts",
    ("phongfit/fitting/_identify.py", 108, "constant 1e-09 -> 1.000000001"):
        "missing test: only the names in the --no-gauge message change (to none); the "
        "parameters are still reported undetermined (checked by hand), and no test reads "
        "that message's names",
    # Reviewed after the run of phongfit/_stats.py alone at fc5f9da (its lines):
    ("phongfit/_stats.py", 75, "unary minus dropped"):
        _EQUIVALENT + "the coefficients are (3, 1 + 3L): rolling along axis +1 or -1 is "
        "rolling along the same axis",
    ("phongfit/fitting/_identify.py", 149, "And -> Or"):
        "not in this module's tests: test_a_weak_direction_below_float32_resolution_is_said_"
        "to_be_unresolved (tests/test_protocol.py, added after the list was set) kills it, "
        "checked by hand",
}

_SWAPS = {ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult,
          ast.Pow: ast.Mult, ast.Lt: ast.LtE, ast.LtE: ast.Lt, ast.Gt: ast.GtE,
          ast.GtE: ast.Gt, ast.Eq: ast.NotEq, ast.NotEq: ast.Eq, ast.And: ast.Or,
          ast.Or: ast.And}


def _docstrings(tree) -> set[int]:
    """ids of the Constant nodes that are docstrings."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.FunctionDef | ast.ClassDef | ast.AsyncFunctionDef):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value,
                                                                      ast.Constant):
                out.add(id(body[0].value))
    return out


def mutation_sites(source: str) -> list[tuple[int, int, str]]:
    """`(index, line, description)` of every mutable place, in the order `ast.walk` finds
    them (the index picks the place again in `mutate`)."""
    tree = ast.parse(source)
    skip = _docstrings(tree)
    sites = []
    for index, node in enumerate(ast.walk(tree)):
        change = _change(node, skip)
        if change is not None:
            sites.append((index, node.lineno, change))
    return sites


def _change(node, skip) -> str | None:
    if isinstance(node, ast.BinOp | ast.BoolOp) and type(node.op) in _SWAPS:
        return f"{type(node.op).__name__} -> {_SWAPS[type(node.op)].__name__}"
    if isinstance(node, ast.Compare) and type(node.ops[0]) in _SWAPS:
        return f"{type(node.ops[0]).__name__} -> {_SWAPS[type(node.ops[0])].__name__}"
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
        return "unary minus dropped"
    if (isinstance(node, ast.Constant) and id(node) not in skip
            and isinstance(node.value, int | float) and not isinstance(node.value, bool)):
        return f"constant {node.value!r} -> {node.value + 1!r}"
    return None


def mutate(source: str, index: int) -> str:
    """`source` with the place `index` of `mutation_sites` changed (in place in the tree: a
    dropped unary minus becomes a unary plus)."""
    tree = ast.parse(source)
    node = next(node for i, node in enumerate(ast.walk(tree)) if i == index)
    if isinstance(node, ast.BinOp | ast.BoolOp):
        node.op = _SWAPS[type(node.op)]()
    elif isinstance(node, ast.Compare):
        node.ops = [_SWAPS[type(node.ops[0])](), *node.ops[1:]]
    elif isinstance(node, ast.UnaryOp):
        node.op = ast.UAdd()
    else:
        node.value = node.value + 1
    return ast.unparse(tree)


def _sample(sites, count):
    if len(sites) <= count:
        return sites
    step = len(sites) / count
    return [sites[int(i * step)] for i in range(count)]


def _run_tests(clone: Path, tests) -> tuple[bool, float]:
    env = {**os.environ, "PYTHONPATH": str(clone), "JAX_PLATFORMS": "cpu"}
    start = time.perf_counter()
    try:
        # One process (-n 0): a mutant's few tests gain nothing from the suite's workers.
        done = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-n", "0", "-p",
                               "no:cacheprovider", *tests], cwd=clone, env=env,
                              capture_output=True, text=True, timeout=TIMEOUT)
        passed = done.returncode == 0
    except subprocess.TimeoutExpired:
        passed = False
    return passed, time.perf_counter() - start


def main(only: list[str] | None = None) -> None:
    """Every module of `TARGETS`, or those of `only` (their own results file, named after
    the first: `15_mutation_check_STEM.md`)."""
    targets = {m: t for m, t in TARGETS.items() if not only or m in only}
    if only and len(targets) != len(only):
        raise SystemExit(f"not in TARGETS: {sorted(set(only) - set(targets))}")
    clone = Path(tempfile.mkdtemp(prefix="phongfit-mutants-"))
    subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
    lines = ["# Mutation check: the share of small wrong changes the tests catch", "",
             f"Up to {PER_MODULE} mutants per module, spread over the file; each runs the "
             "module's tests (below) in a fresh process against a clone; killed = they "
             "fail.", "",
             "| module | tests | mutants | killed | share |", "|---|---|---|---|---|"]
    survivors, total, killed_all = [], 0, 0
    try:
        passed, seconds = _run_tests(clone, sorted({t for ts in targets.values() for t in ts}))
        if not passed:
            raise SystemExit("the unmutated tests fail: nothing to measure")
        for module, tests in targets.items():
            path = clone / module
            original = path.read_text()
            sites = _sample(mutation_sites(original), PER_MODULE)
            killed = 0
            for index, line, change in sites:
                path.write_text(mutate(original, index))
                try:
                    passed, seconds = _run_tests(clone, tests)
                finally:
                    path.write_text(original)
                killed += not passed
                if passed:
                    survivors.append((module, line, change))
                print(f"{module}:{line} {change}: {'survived' if passed else 'killed'} "
                      f"({seconds:.0f} s)", flush=True)
            total += len(sites)
            killed_all += killed
            lines.append(f"| {module} | {', '.join(tests)} | {len(sites)} | {killed} | "
                         f"{killed / max(len(sites), 1):.0%} |")
    finally:
        shutil.rmtree(clone, ignore_errors=True)
    lines += ["", f"In all: {killed_all} of {total} killed ({killed_all / max(total, 1):.0%}).",
              _SHOWN_EQUIVALENT, "", "## Survivors", ""]
    if not survivors:
        lines.append("None.")
    else:
        lines += ["| module | line | change | why it survives |", "|---|---|---|---|"]
        for module, line, change in survivors:
            reason = REASONS.get((module, line, change), "not yet reviewed")
            lines.append(f"| {module} | {line} | {change} | {reason} |")
    lines = _count_equivalent(lines)
    stem = "15_mutation_check" + (f"_{Path(only[0]).stem.lstrip('_')}" if only else "")
    publish(stem, lines)


_SHOWN_EQUIVALENT = "Shown equivalent (reviewed: no test can tell): "


def _count_equivalent(lines: list[str]) -> list[str]:
    """`lines` with the line of `_SHOWN_EQUIVALENT` counted from the survivors' reasons: how
    many survivors are equivalent mutants, and the share killed of the mutants that are not
    (the score tools such as mutmut report once the equivalent ones are marked)."""
    total = killed = equivalent = 0
    for line in lines:
        if line.startswith("In all: "):
            words = line.split()
            killed, total = int(words[2]), int(words[4])
        cells = [c.strip() for c in line.strip("|").split("|")]
        if len(cells) == 4 and cells[0].startswith("phongfit/") and cells[1].isdigit():
            equivalent += cells[3].startswith(_EQUIVALENT)
    rest = total - equivalent
    counted = (f"{_SHOWN_EQUIVALENT}{equivalent} of the survivors; of the other {rest} "
               f"mutants, {killed} killed ({killed / max(rest, 1):.0%}).")
    return [counted if line.startswith(_SHOWN_EQUIVALENT) else line for line in lines]


def annotate() -> None:
    """Fill the survivors' reasons of the written results (every `15_mutation_check*.md`)
    from `REASONS` (a review after the run; the measured rows are left as they are)."""
    for path in sorted((Path(__file__).parent / "results").glob("15_mutation_check*.md")):
        out = []
        for line in path.read_text().splitlines():
            cells = [c.strip() for c in line.strip("|").split("|")]
            if len(cells) == 4 and cells[0].startswith("phongfit/") and cells[1].isdigit():
                reason = REASONS.get((cells[0], int(cells[1]), cells[2]), cells[3])
                line = f"| {cells[0]} | {cells[1]} | {cells[2]} | {reason} |"
            out.append(line)
        if not any(line.startswith(_SHOWN_EQUIVALENT) for line in out):
            at = next(i for i, line in enumerate(out) if line.startswith("In all: "))
            out.insert(at + 1, _SHOWN_EQUIVALENT)
        path.write_text("\n".join(_count_equivalent(out)) + "\n")


if __name__ == "__main__":
    if sys.argv[1:] == ["--annotate"]:
        annotate()
    elif sys.argv[1:2] == ["--only"]:
        main(sys.argv[2:])
    else:
        main()
