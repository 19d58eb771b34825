"""What every experiment does with its results: print the table, write it and its figure
under experiments/results/."""

from pathlib import Path

RESULTS = Path(__file__).parent / "results"


def pyplot():
    """matplotlib's pyplot, drawing to files (no display)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def publish(stem: str, lines, figure=None) -> Path:
    """Print the Markdown table `lines`, write it to `results/STEM.md`, and call
    `figure(path)` for `results/STEM.png` if given."""
    text = "\n".join(lines) + "\n"
    print(text)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{stem}.md").write_text(text)
    if figure is not None:
        figure(RESULTS / f"{stem}.png")
    return RESULTS / f"{stem}.md"


def median_time(f, repeats: int) -> float:
    """The median wall time of `repeats` calls of `f`, in seconds."""
    import statistics
    import time

    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        f()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def commit() -> str:
    """The short commit of the code that runs, with "+changes" where tracked files other than
    the results differ from it (read this before an experiment runs)."""
    import subprocess

    here = Path(__file__).parent
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                          text=True, cwd=here).stdout.strip() or "unknown"
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".",
                            ":(exclude,top)experiments/results"],
                           capture_output=True, text=True, cwd=here).stdout.strip()
    return head + ("+changes" if dirty else "")
