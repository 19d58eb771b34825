"""The experiments README quotes only figures that its experiments' results files hold
(experiments/check_figures.py)."""

import importlib.util
from pathlib import Path

SCRIPT = Path(__file__).parents[1] / "experiments" / "check_figures.py"


def _checker():
    spec = importlib.util.spec_from_file_location("check_figures", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_headline_figure_is_in_a_results_file_of_its_experiments():
    checker = _checker()
    readme = (SCRIPT.parent / "README.md").read_text()
    assert len(list(checker.bullets(readme))) >= 8
    assert checker.missing(readme) == []


def _missing_with_forged_bullet(sentence: str):
    """`check_figures.missing` of the README with a first headline bullet "Forged" that says
    `sentence`, naming the first bullet's experiment."""
    checker = _checker()
    readme = (SCRIPT.parent / "README.md").read_text()
    _, refs, _ = next(checker.bullets(readme))
    forged = readme.replace("## Headline figures", "## Headline figures\n\n"
                            f"- **Forged ({refs[0]}).** {sentence}\n", 1)
    return checker.missing(forged)


def test_the_check_catches_a_figure_no_results_file_holds():
    assert ("Forged", "123456.789") in _missing_with_forged_bullet("A fit takes 123456.789 ms.")


def test_a_ratio_written_with_its_x_is_checked_too():
    """"13.5x" is the figure 13.5 (the check once skipped every number followed by a letter,
    so no ratio of the README was checked)."""
    assert ("Forged", "987.654") in _missing_with_forged_bullet("A fit takes 987.654x a render.")
    assert _checker().NUMBER.findall("8.0x and 2x, not 3xl or e2e") == ["8.0", "2"]
