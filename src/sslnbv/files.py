"""Files the commands own: the cache root, the error log, the code's commit, and run
directories held by one process at a time (any layer may use this module)."""

from __future__ import annotations

import datetime
import errno
import fcntl
import json
import os
import re
import shutil
import time
import traceback
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any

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


def git_commit() -> str | None:
    """The commit of the code this package runs from: its git checkout's HEAD, else the
    one ``git archive`` stamped into the package (a copy of ``src`` outside git)."""
    import subprocess

    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                             cwd=Path(__file__).parent, timeout=5, check=True)
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return stamped_commit(Path(__file__).resolve().parent / COMMIT_STAMP)


COMMIT_STAMP = "COMMIT"
"""File of the package that ``git archive`` fills with the commit (``export-subst`` in
``.gitattributes``); in a checkout it holds the unexpanded placeholder."""


def stamped_commit(path: Path) -> str | None:
    """The commit in a stamp file, or None where it is missing or unexpanded."""
    text = path.read_text().strip() if path.is_file() else ""
    return text if re.fullmatch(r"[0-9a-f]{40}", text) else None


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


JOB_NAME = "job.json"
"""The identity of the job a run directory holds (:class:`RunDirectory`)."""
ASIDE_PREFIX = ".replaced-"
"""Folder inside a run directory holding the run an ``overwrite`` is replacing."""


class RunDirectory:
    """The run-directory protocol of every command that writes a run.

    On :meth:`open` (or entering the ``with`` block): the directory is held
    (:func:`held_directory`, one process at a time); the job it holds is read from
    :data:`JOB_NAME` (or, for a directory written before job files, from ``adopt``); a
    directory holding a run (files matching ``outputs``) of another job is refused unless
    ``overwrite``; a run of the same job is continued where ``resume`` (else refused unless
    ``overwrite``). With ``overwrite`` the old run's files (snapshots included: every file
    matching ``outputs``) are moved aside into ``.replaced-<pid>/``, not deleted: they are
    removed by :meth:`commit`, once the new run has finished, and put back by
    :meth:`abort` where it fails. A run killed on the way leaves them aside; the next run
    that finishes in the directory removes them. Call everything that can refuse the job
    (arguments, files, plants) *before* opening.

    Parameters
    ----------
    path : path
        The run directory (created when missing).
    kind : str
        The command writing it (``train``, ``evaluate``, ...): part of the identity.
    job : dict
        JSON-able identity of the job: what fixes its results.
    outputs : tuple of str
        Glob patterns of the files a run of this kind writes.
    """

    def __init__(self, path: str | Path, kind: str, job: dict[str, Any],
                 outputs: tuple[str, ...], *, overwrite: bool = False, resume: bool = True,
                 adopt: Callable[[Path], dict[str, Any] | None] | None = None,
                 option: str = "--out") -> None:
        self.path, self.kind, self.outputs = Path(path), kind, outputs
        self.job = json.loads(json.dumps({"command": kind, **job}, sort_keys=True))
        self.overwrite, self.resume, self.adopt, self.option = overwrite, resume, adopt, option
        self.aside: Path | None = None
        self._stack: ExitStack | None = None

    def __enter__(self) -> RunDirectory:
        return self.open()

    def __exit__(self, kind: Any, err: Any, tb: Any) -> None:
        if err is None:
            self.commit()
        else:
            self.abort()

    def held(self) -> list[Path]:
        """The files of a run of this kind in the directory."""
        return sorted({p for pattern in self.outputs for p in self.path.glob(pattern)
                       if p.is_file()})

    def previous_job(self) -> dict[str, Any] | None:
        """The identity of the job the directory holds (None: none recorded)."""
        path = self.path / JOB_NAME
        if path.is_file():
            try:
                data = json.loads(path.read_text())
            except ValueError:
                raise ValueError(f"{path} is damaged (not JSON): delete it if the folder "
                                 f"holds nothing you need, or choose another folder") from None
            return data.get("job") if isinstance(data, dict) else None
        if self.adopt is not None and self.held():
            found = self.adopt(self.path)
            return None if found is None else json.loads(json.dumps(
                {"command": self.kind, **found}, sort_keys=True))
        return None

    def open(self) -> RunDirectory:
        """Hold the directory, check what it holds, set a replaced run aside, record the
        job."""
        stack = ExitStack()
        stack.enter_context(held_directory(self.path, self.option))
        try:
            held = self.held()
            previous = self.previous_job()
            if held and (previous != self.job or not self.resume):
                if not self.overwrite:
                    raise FileExistsError(self._refusal(previous, held))
                self._set_aside(held)
            atomic_write_text(self.path / JOB_NAME, json.dumps(
                {"job": self.job, "started": time.strftime("%Y-%m-%dT%H:%M:%S"),
                 "pid": os.getpid()}, indent=1, sort_keys=True) + "\n")
        except BaseException:
            stack.close()
            raise
        self._stack = stack
        return self

    def _refusal(self, previous: dict[str, Any] | None, held: list[Path]) -> str:
        names = ", ".join(p.name for p in held[:4]) + (", ..." if len(held) > 4 else "")
        if previous == self.job:
            return (f"{self.path} already holds this {self.kind} run ({names}): continue it "
                    f"with resume, replace it with overwrite, or choose another folder")
        if previous is None:
            what = f"a {self.kind} run of unrecorded job ({names})"
        else:
            command = previous.get("command", self.kind)
            what = f"another {command} job ({_difference(previous, self.job)})"
        return (f"{self.path} holds {what}: choose another folder, or replace it with "
                f"overwrite")

    def _set_aside(self, held: list[Path]) -> None:
        self.aside = self.path / f"{ASIDE_PREFIX}{os.getpid()}"
        if self.aside.exists():
            shutil.rmtree(self.aside)
        job_file = self.path / JOB_NAME
        for p in [*held, *([job_file] if job_file.is_file() else [])]:
            target = self.aside / p.relative_to(self.path)
            target.parent.mkdir(parents=True, exist_ok=True)
            os.replace(p, target)

    def commit(self) -> None:
        """The new run finished: remove the runs set aside (this one's and a killed
        one's), release the directory."""
        try:
            for old in self.path.glob(f"{ASIDE_PREFIX}*"):
                shutil.rmtree(old, ignore_errors=True)
        finally:
            self.close()

    def abort(self) -> None:
        """The new run failed: put back the run it was replacing, release the directory."""
        try:
            if self.aside is not None and self.aside.is_dir():
                for p in self.held():
                    p.unlink(missing_ok=True)
                (self.path / JOB_NAME).unlink(missing_ok=True)
                for p in sorted(q for q in self.aside.rglob("*") if q.is_file()):
                    target = self.path / p.relative_to(self.aside)
                    target.parent.mkdir(parents=True, exist_ok=True)
                    os.replace(p, target)
                shutil.rmtree(self.aside, ignore_errors=True)
        finally:
            self.close()

    def close(self) -> None:
        """Release the directory (kept as it is)."""
        if self._stack is not None:
            self._stack.close()
            self._stack = None


def _difference(previous: dict[str, Any], job: dict[str, Any]) -> str:
    """What differs between two job identities, as ``key: old here, new asked``."""
    keys = sorted(k for k in set(previous) | set(job) if previous.get(k) != job.get(k))

    def short(v: Any) -> str:
        text = json.dumps(v)
        return text if len(text) <= 40 else text[:37] + "..."

    return "; ".join(f"{k}: {short(previous.get(k))} there, {short(job.get(k))} asked"
                     for k in keys[:3]) or "unrecorded"


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and ``os.replace``."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with named_os_error(tmp):
            tmp.write_text(text)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


@contextmanager
def named_os_error(path: str | Path) -> Iterator[None]:
    """Give an ``OSError`` raised without a file name (a full disk met by ``write``) the
    name of ``path``, the file being written, so that its one line names it."""
    try:
        yield
    except OSError as err:
        if err.filename is None and err.errno is not None:
            raise type(err)(err.errno, err.strerror or str(err), str(path)) from err
        raise


OS_ERROR_HINTS = {
    errno.ENOSPC: "the disk is full: free some space or write elsewhere",
    errno.EDQUOT: "the disk quota is full: free some space or write elsewhere",
    errno.EROFS: "the file system is read-only: write elsewhere",
    errno.EACCES: "permission denied: write where you may, or fix the permissions",
    errno.EPERM: "permission denied: write where you may, or fix the permissions",
    errno.EEXIST: "a file stands where a folder is needed: choose another path",
    errno.ENOTDIR: "a file stands where a folder is needed: choose another path",
    errno.EISDIR: "this is a folder, a file is needed: give a file name",
    errno.ENOENT: "no such file or folder: check the path",
}


def describe_error(err: BaseException) -> str:
    """The one line a user reads for ``err``."""
    if isinstance(err, OSError) and err.errno is not None and err.strerror:
        hint = OS_ERROR_HINTS.get(err.errno, err.strerror)
        if err.filename is None:  # the writers name their file (files.named_os_error)
            return f"{err.strerror} ({hint})"
        return f"{err.filename}: {err.strerror} ({hint})"
    text = str(err.args[0]) if isinstance(err, KeyError) and err.args else str(err)
    return next((line for line in text.splitlines() if line.strip()), type(err).__name__)


def log_traceback(what: str) -> str:
    """Append ``what`` and the current traceback to the error log (:func:`error_log_path`);
    the log's path, or '' where it is unwritable."""
    path = error_log_path()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "a") as fh:
            fh.write(f"--- {datetime.datetime.now().isoformat()} {what}\n")
            fh.write(traceback.format_exc())
    except OSError:
        return ""
    return str(path)
