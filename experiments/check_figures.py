"""Every figure that experiments/README.md's headline figures quote appears in a results file
of the experiments its bullet names.

Each bullet of "## Headline figures" opens with "**Title (NN, MM).**", NN the experiments it
reports. Every number in its text (outside code spans; a range 0.90-1.09 is two numbers, 41 ms
is 41) must appear, as written, in one of those experiments' text results files (the table's
results column, and every `results/NN_*.md` or `.json`). A number that a results file holds
only rounded differently does not count: quote it as the file has it. Prints each figure not
found with its bullet's title, and exits 1 if there is one. References are not figures:
"(NN)" (an experiment) and "#NN" (an issue) are skipped.

Run: `python experiments/check_figures.py` (the test suite runs it: tests/test_figures.py).
"""

import re
import sys
from pathlib import Path

HERE = Path(__file__).parent
RESULTS = HERE / "results"
# A number, and a ratio written with its "x" (13.5x is 13.5).
NUMBER = re.compile(r"(?<![\w.])\d+(?:\.\d+)?(?:e[-+]?\d+)?(?=x\b|(?![\w]|\.\d))")
BULLET = re.compile(r"^- \*\*(?P<title>[^*]*?)\((?P<refs>\d\d(?:, \d\d)*)\)\.\*\*", re.M)


def results_files(readme: str) -> dict[str, list[Path]]:
    """Per experiment number, its text results files: those the README's table names in its
    results column, and every `results/NN_*` Markdown or JSON file."""
    files: dict[str, list[Path]] = {}
    for row in re.finditer(r"^\| `(\d\d)_[^`]*` \|.*\| (?P<results>[^|]*) \|$", readme, re.M):
        number = row.group(1)
        named = []
        for name in re.findall(r"`([^`]+)`", row.group("results")):
            stem = name.split("/")[0].rsplit(".", 1)[0]
            named += [p for p in RESULTS.glob(stem.replace("MODEL", "*") + ".*")]
        named += list(RESULTS.glob(f"{number}_*"))
        files[number] = sorted({p for p in named if p.suffix in (".md", ".json")})
    return files


def bullets(readme: str):
    """`(title, experiment numbers, text)` of each headline bullet, code spans removed."""
    section = readme.split("## Headline figures", 1)[-1]
    starts = list(BULLET.finditer(section))
    for i, match in enumerate(starts):
        end = starts[i + 1].start() if i + 1 < len(starts) else len(section)
        text = section[match.end():end]
        text = re.sub(r"`[^`]*`", "", text)
        text = re.sub(r"\(\d\d(?:, \d\d)*\)|#\d+", "", text)  # experiment and issue numbers
        yield match.group("title").strip(), match.group("refs").split(", "), text


def missing(readme: str) -> list[tuple[str, str]]:
    """`(bullet title, number)` for each quoted number no named results file holds."""
    files = results_files(readme)
    out = []
    for title, refs, text in bullets(readme):
        contents = "\n".join(p.read_text() for ref in refs for p in files.get(ref, []))
        for number in dict.fromkeys(NUMBER.findall(text)):
            pattern = r"(?<![\d.])" + re.escape(number) + r"(?!\d|\.\d)"
            if not re.search(pattern, contents):
                out.append((title, number))
    return out


def main() -> int:
    readme = (HERE / "README.md").read_text()
    found = list(bullets(readme))
    if not found:
        print("no headline bullets found in experiments/README.md")
        return 1
    absent = missing(readme)
    for title, number in absent:
        print(f"{title}: {number} is in no results file of its experiments")
    print(f"{len(found)} bullets checked, {len(absent)} figures not found")
    return 1 if absent else 0


if __name__ == "__main__":
    sys.exit(main())
