"""An evaluation's cycles kept as they finish: ``DIR/records.jsonl``.

The first line is the job: everything that fixes the cycles' results (scenario, planner,
label, seed, ...), and per fold what fixes that fold's (its test plants, its
checkpoint's checksum). Then one finished :class:`CycleRecord` a line, in the order they
finished. A rerun of the same job into the same folder reads them back and runs only the
missing cycles, also when it runs more folds or fewer (a fold's episodes depend on its
number alone, :func:`~sslnbv.evaluation.harness.plan_episodes`); a fold whose plants or
checkpoint changed, or another job, starts afresh. Floats are written with ``repr``, so
a record read back equals the one written.
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict
from pathlib import Path
from typing import Any

from sslnbv.evaluation.harness import CycleRecord, Episode
from sslnbv.files import named_os_error
from sslnbv.world.scenarios import Placement

JOURNAL_NAME = "records.jsonl"
log = logging.getLogger(__name__)


def record_to_dict(record: CycleRecord) -> dict[str, Any]:
    """``record`` as plain JSON types."""
    return asdict(record)


def record_from_dict(data: dict[str, Any]) -> CycleRecord:
    """The inverse of :func:`record_to_dict`."""
    e = dict(data["episode"])
    if isinstance(e["placement"], dict):
        place = e["placement"]
        e["placement"] = Placement(tuple(place["offset_m"]), place["theta_deg"])
    fields = {k: v for k, v in data.items() if k != "episode"}
    return CycleRecord(Episode(**e), **fields)


class Journal:
    """The records file of one evaluation job in ``out_dir``.

    Parameters
    ----------
    out_dir : path
        The evaluation's result folder.
    job : dict
        JSON-able description of the job; records of another job are discarded.
    folds : dict
        JSON-able description of each fold this run evaluates, by fold number; records of
        a fold described otherwise are discarded, those of folds not in ``folds`` kept.
    """

    def __init__(self, out_dir: Path, job: dict[str, Any], folds: dict[int, Any]) -> None:
        self.path = Path(out_dir) / JOURNAL_NAME
        self.done: dict[Episode, CycleRecord] = {}
        job, folds = _plain(job), _plain({str(k): v for k, v in folds.items()})
        kept: dict[str, Any] = {}
        # bytes that are not text (a damaged disk, another file copied over) read as
        # replacement characters: those lines are damaged records, reported below
        lines = self.path.read_bytes().decode("utf-8", errors="replace").splitlines() \
            if self.path.is_file() else []
        previous = _header(lines[0]) if lines else {}
        if lines and not previous:
            log.warning("%s: its first line is not an evaluation's job (the file is "
                        "damaged): every cycle of %s runs again", self.path, out_dir)
        if previous.get("job") == job:
            kept = {k: v for k, v in previous.get("folds", {}).items()
                    if folds.get(k, v) == v}  # unchanged, or not run this time
            damaged: list[str] = []
            for number, line in enumerate(lines[1:], start=2):
                record, problem = _parse(line)
                if record is None:
                    if number < len(lines) or line.endswith("}"):  # not a torn last line
                        damaged.append(f"line {number} ({problem})")
                elif str(record.episode.fold) in kept:
                    self.done[record.episode] = record
            if damaged:
                log.warning("%s: damaged record%s dropped, %s: %s cycle%s run again (delete "
                            "the file to run every cycle again)", self.path,
                            "s" if len(damaged) > 1 else "", ", ".join(damaged[:5]),
                            "their" if len(damaged) > 1 else "its",
                            "s" if len(damaged) > 1 else "")
        header = json.dumps({"job": job, "folds": {**kept, **folds}}, sort_keys=True)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with named_os_error(self.path), open(self.path, "w") as fh:  # drops a torn line
            fh.write(header + "\n")
            fh.writelines(json.dumps(record_to_dict(r)) + "\n" for r in self.done.values())

    def append(self, record: CycleRecord) -> None:
        """Keep ``record`` (on disk at once)."""
        self.done[record.episode] = record
        with named_os_error(self.path), open(self.path, "a") as fh:
            fh.write(json.dumps(record_to_dict(record)) + "\n")


def _plain(value: Any) -> Any:
    """``value`` as it reads back from JSON (tuples become lists)."""
    return json.loads(json.dumps(value))


def _header(line: str) -> dict[str, Any]:
    """The job line, or nothing where it is not one."""
    try:
        header = json.loads(line)
    except ValueError:
        return {}
    return header if isinstance(header, dict) else {}


def _parse(line: str) -> tuple[CycleRecord | None, str]:
    """A record line, or None and what is wrong with it (a line a killed run left
    half-written, or a damaged one)."""
    try:
        data = json.loads(line)
    except ValueError:
        return None, "not JSON"
    try:
        record = record_from_dict(data)
    except (ValueError, KeyError, TypeError, AttributeError) as err:
        return None, f"not a cycle record: {type(err).__name__} {err}"
    problem = _check_record(record)
    return (None, problem) if problem else (record, "")


def _check_record(record: CycleRecord) -> str:
    """What is wrong with the values of a record read back ('' where nothing is)."""
    e = record.episode
    for name in ("fold", "rep", "start_view", "seed"):
        if not _is_int(getattr(e, name)):
            return f"episode.{name} is {getattr(e, name)!r}, not an integer"
    if not isinstance(e.plant, str):
        return f"episode.plant is {e.plant!r}, not a name"
    if not isinstance(record.views, list) or not all(_is_int(v) for v in record.views):
        return f"views is {record.views!r}, not a list of view indices"
    for name in ("ig", "recon_ratio", "plan_time_s", "label", "distance_m", "best_gain"):
        value = getattr(record, name)
        if not isinstance(value, list) or not all(
                v is None or (_is_number(v)) for v in value):
            return f"{name} is {_short(value)}, not a list of numbers"
    if not isinstance(record.organ_recon_ratio, dict):
        return f"organ_recon_ratio is {_short(record.organ_recon_ratio)}, not a mapping"
    if not _is_int(record.n_views):
        return f"n_views is {record.n_views!r}, not an integer"
    return ""


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."
