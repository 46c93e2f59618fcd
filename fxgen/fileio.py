"""Files written whole or not at all, with the permissions the user's umask gives.

* :func:`atomic_path`: one file, written to a temporary name beside the target and renamed.
* :func:`staged_dir`: a set of files, written into a hidden staging folder inside the output
  folder and moved into place together when every one of them is done; when anything fails
  (an error, Ctrl-C) the staging folder is removed and the output folder is as it was.

New files get mode ``0o666 & ~umask`` (``0o644`` under the usual umask 022), as files made with
``open()`` do: ``tempfile`` would make them ``0o600``, unreadable to a lab's web server.
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import sys
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

__all__ = ["STAGING_PREFIX", "atomic_path", "native_output_captured", "file_mode", "file_sha256", "remove_stale_staging",
           "staged_dir"]

#: Name prefix of staging folders (followed by the writing process's id).
STAGING_PREFIX = ".fxgen-staging-"


def _read_umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


#: The umask when fxgen was imported (reading it means setting it, so it is read once, before
#: any writer thread exists).
_UMASK = _read_umask()


def file_mode(directory: bool = False) -> int:
    """The mode a new file (or folder) gets under the process's umask."""
    return (0o777 if directory else 0o666) & ~_UMASK


@contextmanager
def atomic_path(path: Path):
    """Yield a temporary path beside ``path``; rename it onto ``path`` if the block succeeds.

    If the block raises, the temporary file is removed and ``path`` is left as it was.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    try:
        os.fchmod(fd, file_mode())
    finally:
        os.close(fd)
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_staging(folder: Path) -> int:
    """Remove staging folders in ``folder`` left by processes that no longer run (killed while
    writing); the number removed."""
    removed = 0
    for entry in Path(folder).glob(STAGING_PREFIX + "*"):
        pid = entry.name[len(STAGING_PREFIX):].split("-")[0]
        if entry.is_dir() and pid.isdigit() and not _alive(int(pid)):
            shutil.rmtree(entry, ignore_errors=True)
            removed += 1
    return removed


def _missing_parents(path: Path) -> list[Path]:
    out = []
    while not path.exists():
        out.append(path)
        if path.parent == path:
            break
        path = path.parent
    return out


@contextmanager
def staged_dir(out_dir):
    """Yield a staging folder; when the block succeeds, move everything in it into ``out_dir``
    (same relative paths, each file replaced atomically), else remove it.

    On failure, folders this call created for ``out_dir`` are removed again if they are empty,
    so a failed command leaves no trace.
    """
    out_dir = Path(out_dir)
    created = _missing_parents(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    remove_stale_staging(out_dir)
    stage = Path(tempfile.mkdtemp(prefix=f"{STAGING_PREFIX}{os.getpid()}-", dir=out_dir))
    ok = False
    try:
        yield stage
        for src in sorted(p for p in stage.rglob("*") if p.is_file()):
            dst = out_dir / src.relative_to(stage)
            dst.parent.mkdir(parents=True, exist_ok=True)
            os.replace(src, dst)
        ok = True
    finally:
        shutil.rmtree(stage, ignore_errors=True)
        if not ok:
            for folder in created:  # deepest first
                try:
                    folder.rmdir()
                except OSError:
                    break


def file_sha256(path) -> str:
    """SHA-256 of a file's bytes, in hex."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


@contextmanager
def native_output_captured(log: logging.Logger | None = None):
    """Run the block with the process's standard output and error (file descriptors 1 and 2)
    sent to a temporary file, and what native code printed there logged at DEBUG level to
    ``log`` instead: a library's C++ warnings (OpenEXR's binding prints one on *stdout* for a
    truncated file) never reach the user's terminal, nor a ``--json`` report on stdout.

    The descriptors are the whole process's: keep the block short (one file read)."""
    log = log or logging.getLogger(__name__)
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (AttributeError, ValueError, OSError):
            pass
    try:
        saved = (os.dup(1), os.dup(2))
    except OSError:  # no such descriptors (an embedded interpreter): nothing to keep clean
        yield
        return
    libc = ctypes.CDLL(None)
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 1)
        os.dup2(tmp.fileno(), 2)
        try:
            yield
        finally:
            libc.fflush(None)  # C stdio's buffers (C++ streams share them) into the file
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)
            tmp.seek(0)
            text = tmp.read().decode("utf-8", "replace").strip()
            if text:
                log.debug("native library output: %s", text)
