"""What the CLI shows while a fit runs: the loss per evaluation (for `--plot`), or a
heartbeat that keeps the compiled fit cacheable."""

from __future__ import annotations

import sys
import threading
import time


class Progress:
    """Records the loss at each solver evaluation (for the `--plot` loss curve) and prints it
    on stderr once a fit has taken more than a second."""

    def __init__(self, quiet: bool):
        self.quiet, self.begin, self.losses = quiet, time.perf_counter(), []

    def __call__(self, ssr) -> None:
        self.losses.append(float(ssr))
        if not self.quiet and time.perf_counter() - self.begin > 1.0:
            print(f"  evaluation {len(self.losses):3d}  loss {float(ssr):.6e}", file=sys.stderr)


class Heartbeat:
    """Says on stderr, every two seconds after the first, that the fit is still running and
    for how long. It runs on a thread of its own and never enters the compiled fit, so the
    fit stays in the persistent compilation cache (a host callback would keep it out)."""

    def __init__(self, quiet: bool):
        self.quiet, self.done = quiet, threading.Event()

    def __enter__(self):
        if not self.quiet:
            begin = time.perf_counter()

            def beat():
                while not self.done.wait(2.0):
                    print(f"  fitting... {time.perf_counter() - begin:.0f} s", file=sys.stderr,
                          flush=True)

            threading.Thread(target=beat, daemon=True).start()
        return self

    def __exit__(self, *exc):
        self.done.set()
