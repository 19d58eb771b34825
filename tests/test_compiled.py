"""The cache folder's bound (`phongfit._compiled`): the entries used least recently go first,
an entry's files go together, another process's write in progress stays, and a folder is
trimmed only where something changed in it."""

import os

import pytest

from phongfit import _compiled
from phongfit._cli import main
from phongfit._compiled import KEEP, SOLVES, trim, trim_watched, watch

MB = 2**20


def entry(path, megabytes: float, used: float):
    """A file of `megabytes` (sparse) at `path`, last read and written at `used` (s)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as handle:
        handle.truncate(int(megabytes * MB))
    os.utime(path, (used, used))
    return path


def test_the_least_recently_used_entries_go_first_down_to_keep_of_the_limit(tmp_path):
    old = entry(tmp_path / "jit_old-aa-cache", 4, 1000)
    # a stored solve and its record: one entry, last used at the later of the two
    solve = entry(tmp_path / SOLVES / "bb.jaxexport", 4, 2000)
    record = entry(tmp_path / SOLVES / "bb.after", 0.001, 2500)
    read = entry(tmp_path / "jit_read-cc-cache", 4, 1500)
    os.utime(read, (8000, 1500))  # read since it was written: its access time counts
    new = entry(tmp_path / "jit_new-dd-cache", 4, 3000)
    removed = trim(tmp_path, 12 * MB)
    assert not old.exists() and not solve.exists() and not record.exists()
    assert read.exists() and new.exists()
    assert removed == 8 * MB + int(0.001 * MB)
    assert sum(p.stat().st_size for p in tmp_path.rglob("*") if p.is_file()) <= KEEP * 12 * MB


def test_an_entrys_files_go_together(tmp_path):
    cache = entry(tmp_path / "jit_a-ee-cache", 8, 1000)
    atime = entry(tmp_path / "jit_a-ee-atime", 0.001, 1000)
    keep = entry(tmp_path / "jit_b-ff-cache", 1, 5000)
    trim(tmp_path, 4 * MB)
    assert not cache.exists() and not atime.exists() and keep.exists()


def test_a_folder_within_its_limit_is_left_as_it_is(tmp_path):
    files = [entry(tmp_path / f"jit_{i}-{i}-cache", 1, 1000 + i) for i in range(4)]
    assert trim(tmp_path, 4 * MB) == 0
    assert all(f.exists() for f in files)


def test_a_write_in_progress_stays_and_an_abandoned_one_goes(tmp_path):
    import time

    writing = entry(tmp_path / SOLVES / "tmpa1b2.tmp", 8, time.time())
    abandoned = entry(tmp_path / SOLVES / "tmpc3d4.tmp", 8, 1000)
    trim(tmp_path, 4 * MB)
    assert writing.exists() and not abandoned.exists()


def test_a_folder_is_trimmed_only_where_something_changed_in_it(tmp_path, monkeypatch):
    monkeypatch.setattr(_compiled, "_watched", {})
    monkeypatch.setattr(_compiled.atexit, "register", lambda fn: None)
    over = entry(tmp_path / "jit_old-aa-cache", 8, 1000)
    watch(tmp_path, 4 * MB)
    trim_watched()
    assert over.exists()  # nothing added: no scan of the folder
    entry(tmp_path / "jit_new-bb-cache", 1, 5000)
    trim_watched()
    assert not over.exists()


@pytest.mark.parametrize("value", ["lots", "0", "-5", "nan", "inf"])
def test_a_bad_cache_limit_is_an_input_error(value, monkeypatch, capsys, tmp_path):
    monkeypatch.setenv("PHONGFIT_CACHE_MAX_MB", value)
    monkeypatch.setenv("PHONGFIT_CACHE", str(tmp_path))
    assert main(["check", str(tmp_path)]) == 2
    error = capsys.readouterr().err
    assert "PHONGFIT_CACHE_MAX_MB" in error and repr(value) in error
    assert "Traceback" not in error
