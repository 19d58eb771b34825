"""The `phongfit` command line: fit, render, check, export, import, evaluate, plan (and
commands that other packages add through the `phongfit.commands` entry point group, such as
data_synth's `synth` and `demo`)."""

from __future__ import annotations

import argparse
import os
import signal
import sys
from importlib.metadata import entry_points

from . import _commands, _fit, _import, _plan
from ._common import EXIT_BAD_INPUT, EXIT_OK, Interrupts, interruptible, setup_jax


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="phongfit", description=" ".join(__doc__.split()))
    parser.add_argument("--float32", action="store_true",
                        help="compute in float32 (default: float64)")
    parser.add_argument("--version", action="store_true", help="print the version")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module in (_fit, _commands, _import, _plan):
        module.register(commands)
    for plugin in entry_points(group="phongfit.commands"):
        plugin.load()(commands)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.version:
        import phongfit

        print(phongfit.__version__)
        return EXIT_OK
    if not getattr(args, "run", None):
        parser.print_help()
        return EXIT_BAD_INPUT
    from .._compiled import trim_watched
    from .._errors import InputError
    from ..fitting._stored import stored_solves

    previous = {sig: signal.signal(sig, Interrupts.handle)
                for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        with stored_solves(setup_jax(args.float32)):
            return interruptible(args.run, args)
    except InputError as error:
        print(f"phongfit: error: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    finally:  # an in-process caller gets its own handlers back
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        trim_watched()  # the cache folder to its limit (`run` ends before atexit would)


def run() -> None:
    """The `phongfit` program: `main`, then the process ends at once with its exit code.

    An interpreter that has imported JAX takes a third of a second or more to tear itself
    down (freeing every module and object), after the result is already written. The run
    ends once what JAX still owes is done (ordered effects, the distributed service), and
    every stream is flushed."""
    code = main()
    import jax

    jax.effects_barrier()
    jax.distributed.shutdown()  # a no-op unless --distributed started it
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
