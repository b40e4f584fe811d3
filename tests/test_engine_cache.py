"""The engine's cache of generated sources (analysis.engine.codegen)."""

import errno
import hashlib
import importlib.util
import os
import pathlib
import sys

import pytest

from flexforce.analysis.engine import codegen

# Small enough to compile in a moment; cached by numba like a diagram's loop.
SOURCE = '''\
from numba import njit


@njit(cache=True)
def sixth(dt):
    return dt / 6.0
'''


@pytest.fixture(autouse=True)
def new_process(monkeypatch):
    """Nothing imported yet, as in a new process; bytecode written, as
    without PYTHONDONTWRITEBYTECODE."""
    forget(monkeypatch)
    monkeypatch.setattr(sys, "dont_write_bytecode", False)


def cached_file(cache_dir):
    digest = hashlib.sha256(SOURCE.encode()).hexdigest()[:20]
    return cache_dir / f"diagram_{digest}.py"


def forget(monkeypatch):
    """What this process imported, as if it were a new one."""
    monkeypatch.setattr(codegen, "_MODULES", {})


def load(cache_dir, monkeypatch):
    """`SOURCE` loaded through the cache, in a new process; whether the
    check ran (the source was written)."""
    forget(monkeypatch)
    checked = []
    module, _ = codegen.load_module(SOURCE, cache_dir, False,
                                    lambda: checked.append(True))
    return module, bool(checked)


def test_a_truncated_source_is_written_again(tmp_path, monkeypatch,
                                             capsys):
    module, checked = load(tmp_path, monkeypatch)
    assert checked and module.sixth(1.0) == 1.0 / 6.0
    path = cached_file(tmp_path)
    path.write_bytes(SOURCE.encode()[:40])
    forget(monkeypatch)
    with pytest.raises(FileNotFoundError, match="damaged"):
        codegen.import_module_file(path)
    module, checked = load(tmp_path, monkeypatch)
    assert checked and module.sixth(1.0) == 1.0 / 6.0
    assert path.read_text() == SOURCE
    assert "does not hold its source" in capsys.readouterr().err
    assert load(tmp_path, monkeypatch)[1] is False   # now it is cached


def test_an_edited_source_is_written_again_and_its_code_not_run(
        tmp_path, monkeypatch):
    load(tmp_path, monkeypatch)
    path = cached_file(tmp_path)
    path.write_text(SOURCE.replace("6.0", "5.0"))    # valid, same size
    forget(monkeypatch)
    with pytest.raises(FileNotFoundError, match="damaged"):
        codegen.import_module_file(path)
    # What a run before the check did, a second after the edit: import the
    # edited file, which left its bytecode and numba's machine code in the
    # caches.
    pathlib.Path(importlib.util.cache_from_source(str(path))).unlink()
    spec = importlib.util.spec_from_file_location("edited_diagram", path)
    edited = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(edited)
    assert edited.sixth(1.0) == 0.2
    module, checked = load(tmp_path, monkeypatch)
    assert checked and module.sixth(1.0) == 1.0 / 6.0
    assert path.read_text() == SOURCE


def no_space(write, path, data):
    """Path.write_bytes on a full disk: part of the data, then ENOSPC."""
    write(path, data[:len(data) // 2])
    raise OSError(errno.ENOSPC, "No space left on device")


def denied(replace, source, target):
    """os.replace in a directory that cannot be written."""
    raise PermissionError(errno.EACCES, "Permission denied", str(target))


# What fails, the argument that names the file written, how it fails.
FAILURES = {"full disk": (pathlib.Path, "write_bytes", 0, no_space),
            "read-only": (os, "replace", 1, denied)}


@pytest.mark.parametrize("failure", FAILURES)
def test_an_unwritable_cache_compiles_in_a_temporary_directory(
        failure, tmp_path, monkeypatch, capsys):
    owner, name, written, fail = FAILURES[failure]
    real = getattr(owner, name)
    cache_dir = tmp_path / "engine"

    def failing(*args):
        if pathlib.Path(args[written]).parent == cache_dir:
            return fail(real, *args)
        return real(*args)

    monkeypatch.setattr(owner, name, failing)
    monkeypatch.setattr(codegen, "_TEMPORARY", [], raising=False)
    module, checked = load(cache_dir, monkeypatch)
    assert checked and module.sixth(1.0) == 1.0 / 6.0
    [fallback] = codegen._TEMPORARY
    assert pathlib.Path(module.__file__).parent == fallback
    warning = capsys.readouterr().err
    assert f"cannot write the engine's cache {cache_dir}" in warning
    assert "FLEXFORCE_CACHE_DIR" in warning
    assert list(cache_dir.iterdir()) == []           # no partial file left
    assert not list(fallback.glob("*.tmp"))


@pytest.mark.parametrize("writable", [True, False])
def test_the_compile_message_promises_only_a_cache_it_can_write(
        writable, tmp_path, monkeypatch, capsys):
    if writable:
        cache_dir = tmp_path / "engine"
    else:
        (tmp_path / "file").write_text("")      # no directory can be made
        cache_dir = tmp_path / "file" / "engine"
    monkeypatch.setattr(codegen, "_TEMPORARY", [], raising=False)
    forget(monkeypatch)
    module, _ = codegen.load_module(SOURCE, cache_dir, True, lambda: None)
    assert module.sixth(1.0) == 1.0 / 6.0
    message, *warning = capsys.readouterr().err.splitlines()
    assert "compiling the diagram" in message
    assert ("later runs load it from" in message) == writable
    assert bool(warning) == (not writable)


def test_a_second_process_waits_for_the_compiling_one(tmp_path, capsys):
    # flock locks one open file against another, in one process as in two:
    # a thread stands for the process that compiles first.
    import threading
    import time
    holding, release = threading.Event(), threading.Event()

    def first():
        with codegen.compile_lock(SOURCE, tmp_path, False):
            holding.set()
            release.wait(5.0)

    thread = threading.Thread(target=first)
    thread.start()
    holding.wait(5.0)
    threading.Timer(0.5, release.set).start()
    start = time.perf_counter()
    with codegen.compile_lock(SOURCE, tmp_path, True):
        waited = time.perf_counter() - start
    thread.join()
    assert waited > 0.4
    assert "another process is compiling this diagram; waiting" in \
        capsys.readouterr().err
    # Once the source is loaded here, nothing waits.
    codegen._MODULES[hashlib.sha256(SOURCE.encode()).hexdigest()[:20]] = None
    with codegen.compile_lock(SOURCE, tmp_path, True):
        pass
    assert capsys.readouterr().err == ""
