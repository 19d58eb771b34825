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


def test_the_check_catches_a_figure_no_results_file_holds():
    checker = _checker()
    readme = (SCRIPT.parent / "README.md").read_text()
    title, refs, text = next(checker.bullets(readme))
    forged = readme.replace("## Headline figures", "## Headline figures\n\n"
                            f"- **Forged ({refs[0]}).** A fit takes 123456.789 ms.\n", 1)
    assert ("Forged", "123456.789") in checker.missing(forged)


def test_a_ratio_written_with_its_x_is_checked_too():
    """"13.5x" is the figure 13.5 (the check once skipped every number followed by a letter,
    so no ratio of the README was checked)."""
    checker = _checker()
    readme = (SCRIPT.parent / "README.md").read_text()
    title, refs, text = next(checker.bullets(readme))
    forged = readme.replace("## Headline figures", "## Headline figures\n\n"
                            f"- **Forged ({refs[0]}).** A fit takes 987.654x a render.\n", 1)
    assert ("Forged", "987.654") in checker.missing(forged)
    assert checker.NUMBER.findall("8.0x and 2x, not 3xl or e2e") == ["8.0", "2"]
