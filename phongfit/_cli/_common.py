"""What every command shares: the exit codes, JAX's set-up, `--known` parsing, reading a
parameter file, the printed summary of a fit, and the handling of interrupts."""

from __future__ import annotations

import contextlib
import json
import os
import sys
import threading
from pathlib import Path

from ..models import get_model

EXIT_OK, EXIT_NOT_DETERMINED, EXIT_BAD_INPUT = 0, 1, 2


def setup_jax(float32: bool) -> Path | None:
    """Precision and the caches (`phongfit._compiled`); returns the folder for stored solves
    (None: no cache)."""
    import jax

    from .._compiled import cache_folder, use_cache

    jax.config.update("jax_enable_x64", not float32)
    folder = cache_folder()
    return None if folder is None else use_cache(folder)


def parse_known(pairs: list[str]) -> dict:
    from .._errors import InputError

    known: dict = {}
    for pair in pairs or []:
        key, sep, value = pair.partition("=")
        if not sep:
            raise InputError(f"expected KEY=VALUE, got {pair!r}", field="--known")
        try:
            parsed = json.loads(value)
        except json.JSONDecodeError:
            raise InputError(f"the value of {key} is not JSON: {value!r}",
                             field="--known") from None
        if key.startswith("IL[") and key.endswith("]"):
            index = key[3:-1].strip()
            if not index.isdigit():
                raise InputError(f"expected a light number in {key!r}, e.g. IL[0]=0.5",
                                 field="--known")
            known.setdefault("IL", {})[int(index)] = parsed
        else:
            known[key] = parsed
    return known


class Interrupts:
    """SIGINT and SIGTERM end the run at once with exit code 130, except while an output file
    is being written: then the write completes (it renames a finished temporary file into
    place) and the run ends after it. So no partial result can exist, and nothing is raised
    into whatever Python happens to be running (a JAX callback, a finaliser), which would
    print a traceback."""

    writing = False
    pending = False

    @classmethod
    def handle(cls, signum, frame):
        if cls.writing:
            cls.pending = True
            return
        cls.stop()

    @staticmethod
    def stop():
        sys.stdout.flush()
        print("phongfit: interrupted; no result was written", file=sys.stderr, flush=True)
        os._exit(130)

    @classmethod
    @contextlib.contextmanager
    def writing_outputs(cls):
        cls.writing = True
        try:
            yield
        finally:
            cls.writing = False
            if cls.pending:
                print("phongfit: interrupted after writing its output", file=sys.stderr,
                      flush=True)
                os._exit(130)


def summary(result, truth=None) -> str:
    import numpy as np

    rows = result.table()
    same_kind = truth is not None and type(truth) is type(result.params)
    true = np.asarray(get_model(result.model).to_vector(truth)) if same_kind else None
    lines = [f"{'parameter':<10} {'estimate':>12} {'± stderr':>12}"
             + (f" {'truth':>12}" if true is not None else "")]
    for i, (name, value, err) in enumerate(rows):
        err_text = ("-" if np.isnan(err) else "undetermined" if not np.isfinite(err)
                    else f"{err:.3g}")
        line = f"{name:<10} {value:>12.6g} {err_text:>12}"
        if true is not None:
            line += f" {float(true[i]):>12.6g}"
        lines.append(line)
    status = "converged" if result.converged else "NOT converged"
    lines.append(f"model {result.model}: rmse {result.rmse:.4g}, {result.steps} steps, "
                 f"{status}")
    identifiability = getattr(result, "identifiability", None)
    if identifiability is not None:
        lines += [f"gauge: {g}" for g in identifiability.gauges]
    lines += [f"warning: {w}" for w in getattr(result, "warnings", ())]
    lines += [f"undetermined: {n}" for n in getattr(result, "undetermined", ())]
    return "\n".join(lines)


def read_params(path: Path, kind: str, extra: tuple[str, ...] = ()):
    """`(params, model name)` from a parameter JSON or a result JSON (its `params`); the
    top-level keys `extra` are not parameters (they are left to the caller)."""
    from .._errors import InputError
    from ..models import params_from_dict

    if not path.is_file():
        raise InputError(f"the {kind} file does not exist", file=str(path))
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise InputError(f"not valid JSON ({error})", file=str(path)) from None
    values = doc.get("params", doc) if isinstance(doc, dict) else doc
    if isinstance(values, dict):
        values = {k: v for k, v in values.items() if k not in extra}
    params = params_from_dict(values, source=str(path))
    return params, get_model(values.get("model", "phong")).name


def read_albedo(path: Path):
    """A textured result's albedo map (`"texture": {"albedo": FILE}`, beside the result), or
    None for a result without one."""
    from .._errors import InputError
    from ..io._imageio import read_image

    doc = json.loads(path.read_text())
    texture = doc.get("texture") if isinstance(doc, dict) else None
    name = texture.get("albedo") if isinstance(texture, dict) else None
    if name is None:
        return None
    where = path.parent / name
    if not where.is_file():
        raise InputError(f"the result's albedo map {name} is not beside it", file=str(path),
                         field="texture.albedo")
    return read_image(where)


def interruptible(run, args) -> int:
    """`run(args)` on a worker thread while the main thread waits in short slices, so that
    SIGINT and SIGTERM are handled within a fraction of a second even while the worker
    waits inside XLA (Python runs signal handlers on the main thread only, and not while it
    is blocked in native code)."""
    outcome: dict = {}

    def target():
        try:
            outcome["value"] = run(args)
        except BaseException as error:  # re-raised on the main thread
            outcome["error"] = error

    worker = threading.Thread(target=target, name="phongfit-run", daemon=True)
    worker.start()
    while worker.is_alive():
        worker.join(0.1)
    if "error" in outcome:
        raise outcome["error"]
    return outcome["value"]
