"""Files the commands own: the cache root, the error log, and run directories held by
one process at a time (any layer may use this module)."""

from __future__ import annotations

import fcntl
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

LOCK_NAME = ".lock"
"""The lock file inside a held directory; it holds the owner's pid."""
STALE_PATTERNS = (".*.tmp-*", "*.tmp")
"""Temporaries of atomic writes (checkpoints, PLY files) that a killed writer leaves."""


class DirectoryInUse(BlockingIOError):
    """Another process holds the directory."""


def cache_root() -> Path:
    """``$SSLNBV_CACHE``, or ``~/.cache/sslnbv`` when the variable is unset."""
    root = os.environ.get("SSLNBV_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "sslnbv"


def error_log_path() -> Path:
    """Where the commands write the traceback of an error they report in one line."""
    return cache_root() / "logs" / "last-error.log"


def check_folder(path: Path, option: str = "--out") -> Path:
    """``path``, unless a file stands there (then one clear error naming ``option``)."""
    if path.exists() and not path.is_dir():
        raise NotADirectoryError(f"{option} {path} is a file; name a folder (it is created "
                                 f"when missing)")
    return path


@contextmanager
def held_directory(path: str | Path, option: str = "--out") -> Iterator[Path]:
    """Hold ``path`` (created when missing) for this process while the block runs.

    An advisory lock (``flock``) on ``path/.lock``: a second process gets
    :class:`DirectoryInUse` naming the owner's pid. The lock ends with the process, so a
    killed owner leaves no stale lock; the temporaries it left are removed here.
    """
    path = check_folder(Path(path), option)
    path.mkdir(parents=True, exist_ok=True)
    with open(path / LOCK_NAME, "a+") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.seek(0)
            owner = fh.read().strip() or "unknown"
            raise DirectoryInUse(f"{option} {path} is in use by another sslnbv process (pid "
                                 f"{owner}); wait for it to finish or choose another "
                                 f"{option}") from None
        fh.seek(0)
        fh.truncate()
        fh.write(f"{os.getpid()}\n")
        fh.flush()
        remove_stale_temporaries(path)
        yield path


def remove_stale_temporaries(path: Path) -> list[Path]:
    """Delete the temporaries (:data:`STALE_PATTERNS`) under a directory this process
    holds; returns what was removed."""
    stale = sorted({p for pattern in STALE_PATTERNS for p in path.rglob(pattern)
                    if p.is_file()})
    for p in stale:
        p.unlink(missing_ok=True)
    return stale
