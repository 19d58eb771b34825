"""Fits across machines: one fit over several processes with `jax.distributed`.

Every process runs the same program. Each decodes its share of the images (image i goes to
process i mod N) and the decoded pixels are all-gathered, so that every process holds the
same dataset; the fit then splits its pixels over the devices of every process
(`phongfit.fitting._shard`), and a step costs one all-reduce of the normal equations. Before JAX
connects, the processes meet at the coordinator's address over plain TCP, so that a missing
or misnumbered process is an `InputError` naming it, not an abort inside JAX."""

from __future__ import annotations

import socket
import time
from collections.abc import Callable, Sequence

import jax
import numpy as np

from .._errors import InputError

TIMEOUT = 300.0  # seconds the processes wait for one another at the start


def initialize_distributed(coordinator: str | None = None, num_processes: int | None = None,
               process_id: int | None = None, *, timeout: float = TIMEOUT) -> tuple[int, int]:
    """Join a fit over several processes; call it before any JAX computation.

    **Arguments:**

    - `coordinator`: `"HOST:PORT"` of process 0, which every process can reach.
    - `num_processes`: how many processes take part.
    - `process_id`: this process's number, from 0 to `num_processes - 1`.
    - `timeout`: seconds to wait for every process to arrive.

    All three left out: JAX's cluster detection (SLURM, Open MPI, ...) supplies them.

    **Returns:** `(process_id, num_processes)`.
    """
    if jax.distributed.is_initialized():
        return jax.process_index(), jax.process_count()
    given = [v is not None for v in (coordinator, num_processes, process_id)]
    if not any(given):
        _start_jax(None, None, None, timeout, "the cluster's environment")
        return jax.process_index(), jax.process_count()
    if not all(given):
        raise InputError("give the coordinator, the number of processes and this process's id "
                         "together (or none of them, on a cluster JAX detects)",
                         field="distributed")
    host, port = _address(coordinator)
    if isinstance(num_processes, bool) or not isinstance(num_processes, int) \
            or num_processes < 1:
        raise InputError(f"expected a number of processes of at least 1, got "
                         f"{num_processes!r}", field="num_processes")
    if isinstance(process_id, bool) or not isinstance(process_id, int) \
            or not 0 <= process_id < num_processes:
        raise InputError(f"expected a process id from 0 to {num_processes - 1}, got "
                         f"{process_id!r}", field="process_id")
    if not timeout > 0:
        raise InputError(f"expected a timeout above 0 seconds, got {timeout!r}",
                         field="timeout")
    if num_processes > 1:
        (_host_rendezvous if process_id == 0 else _join_rendezvous)(
            host, port, num_processes, process_id, timeout)
    _start_jax(f"{host}:{port}", num_processes, process_id, timeout, coordinator)
    return process_id, num_processes


def active() -> bool:
    """Whether this process is one of several in a fit."""
    return jax.distributed.is_initialized() and jax.process_count() > 1


def processes() -> int:
    """How many processes take part (1 when not distributed)."""
    return jax.process_count() if jax.distributed.is_initialized() else 1


def decode_shared(decode: Callable, items: Sequence, map_fn: Callable = map) -> list:
    """`[decode(item) for item in items]`, each decoded by one process and then gathered by
    all: `decode` returns `(pixels (H, W, 3) float64, full range or None)`; an
    `InputError` in any process is raised in every process."""
    count, me, total = len(items), jax.process_index(), jax.process_count()
    mine = list(range(me, count, total))
    meta = np.zeros((count + 1, 3), np.int32)  # per image: height, width, full range + 1
    decoded, error = {}, None
    try:
        decoded = dict(zip(mine, map_fn(decode, [items[i] for i in mine])))
    except InputError as raised:
        error, meta[count, 0] = raised, 1
    for i, (pixels, full_range) in decoded.items():
        meta[i] = (*pixels.shape[:2], 0 if full_range is None else full_range + 1)
    every = np.asarray(_gather(meta))
    failed = [k for k in range(total) if every[k, count, 0]]
    if error is not None:
        raise error
    if failed:
        raise InputError(f"process {failed[0]} could not read its share of the images (its "
                         "own message names the file)", field="images")
    meta = every[:, :count].sum(axis=0)
    sizes = meta[:, 0].astype(np.int64) * meta[:, 1] * 3
    length = max(int(sum(sizes[i] for i in range(k, count, total))) for k in range(total))
    payload = np.zeros(max(length, 1), np.float64)
    at = 0
    for i in mine:
        payload[at:at + sizes[i]] = decoded[i][0].ravel()
        at += sizes[i]
    # As 32-bit words: the pixels arrive bit for bit, whether or not JAX runs in float64.
    rows = np.asarray(_gather(payload.view(np.uint32)))
    out = []
    offsets = [0] * total
    for i in range(count):
        k = i % total
        flat = rows[k].view(np.float64)[offsets[k]:offsets[k] + sizes[i]]
        offsets[k] += sizes[i]
        out.append((flat.reshape(int(meta[i, 0]), int(meta[i, 1]), 3).copy(),
                    None if meta[i, 2] == 0 else int(meta[i, 2]) - 1))
    return out


def _gather(array: np.ndarray):
    from jax.experimental import multihost_utils

    return multihost_utils.process_allgather(array)


def _address(coordinator) -> tuple[str, int]:
    host, sep, port = str(coordinator).rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise InputError(f"expected HOST:PORT with a port from 1 to 65535, got "
                         f"{coordinator!r}", field="coordinator")
    return host, int(port)


def _start_jax(address, num_processes, process_id, timeout, where) -> None:
    try:
        jax.distributed.initialize(address, num_processes, process_id,
                                   initialization_timeout=max(int(timeout), 1))
    except (RuntimeError, ValueError) as error:
        text = str(error).splitlines()[0] if str(error) else type(error).__name__
        raise InputError(f"could not start the distributed fit from {where}: {text} (call "
                         "it before any JAX computation)", field="distributed") from None


def _host_rendezvous(host, port, num_processes, _, timeout) -> None:
    """Process 0: wait at the coordinator's port until every other process has said who it
    is, then tell them all to go on (or what was wrong)."""
    deadline = time.monotonic() + timeout
    server = socket.create_server(("", port), reuse_port=False)
    arrived: dict[int, socket.socket] = {}
    try:
        while len(arrived) < num_processes - 1:
            server.settimeout(max(deadline - time.monotonic(), 0.01))
            try:
                conn, _ = server.accept()
            except TimeoutError:
                missing = sorted(set(range(1, num_processes)) - set(arrived))
                _answer(arrived.values(), "error: the other processes did not all arrive")
                raise InputError(f"process(es) {', '.join(map(str, missing))} did not reach "
                                 f"the coordinator {host}:{port} within {timeout:g} s",
                                 field="distributed") from None
            problem, pid = _hello(conn, num_processes, arrived)
            if problem:
                _answer([conn, *arrived.values()], f"error: {problem}")
                raise InputError(problem, field="distributed")
            arrived[pid] = conn
        _answer(arrived.values(), "ok")
    finally:
        server.close()


def _hello(conn, num_processes, arrived) -> tuple[str | None, int]:
    conn.settimeout(10)
    try:
        words = conn.recv(64).decode(errors="replace").split()
        pid, count = int(words[0]), int(words[1])
    except (OSError, ValueError, IndexError):
        return "a process that reached the coordinator did not say who it is", -1
    if count != num_processes:
        return (f"process {pid} was started with {count} processes, process 0 with "
                f"{num_processes}"), pid
    if pid in arrived or not 1 <= pid < num_processes:
        return f"two processes, or none of 1..{num_processes - 1}, have the id {pid}", pid
    return None, pid


def _answer(connections, text: str) -> None:
    for conn in connections:
        try:
            conn.sendall((text + "\n").encode())
            conn.settimeout(2)
            conn.recv(1)  # the other side closes first, so that this port is free at once
        except OSError:
            pass
        conn.close()


def _join_rendezvous(host, port, num_processes, process_id, timeout) -> None:
    """Processes 1..N-1: say who this is to process 0 and wait for its go."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            conn = socket.create_connection((host, port), timeout=2)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise InputError(f"no coordinator answered at {host}:{port} within "
                                 f"{timeout:g} s (is process 0 running there?)",
                                 field="coordinator") from None
            time.sleep(0.2)
    with conn:
        conn.sendall(f"{process_id} {num_processes}\n".encode())
        conn.settimeout(max(deadline - time.monotonic(), 1))
        try:
            reply = conn.recv(256).decode(errors="replace").strip()
        except OSError:
            reply = ""
    if reply != "ok":
        raise InputError(f"the coordinator at {host}:{port} refused this process: "
                         f"{reply.removeprefix('error: ') or 'no answer'}",
                         field="distributed")
