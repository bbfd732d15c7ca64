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
from dataclasses import asdict
from pathlib import Path
from typing import Any

from sslnbv.evaluation.harness import CycleRecord, Episode
from sslnbv.world.scenarios import Placement

JOURNAL_NAME = "records.jsonl"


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
        lines = self.path.read_text().splitlines() if self.path.is_file() else []
        previous = _header(lines[0]) if lines else {}
        if previous.get("job") == job:
            kept = {k: v for k, v in previous.get("folds", {}).items()
                    if folds.get(k, v) == v}  # unchanged, or not run this time
            for line in lines[1:]:
                record = _parse(line)
                if record is not None and str(record.episode.fold) in kept:
                    self.done[record.episode] = record
        header = json.dumps({"job": job, "folds": {**kept, **folds}}, sort_keys=True)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "w") as fh:  # rewritten whole: drops a torn last line
            fh.write(header + "\n")
            fh.writelines(json.dumps(record_to_dict(r)) + "\n" for r in self.done.values())

    def append(self, record: CycleRecord) -> None:
        """Keep ``record`` (on disk at once)."""
        self.done[record.episode] = record
        with open(self.path, "a") as fh:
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


def _parse(line: str) -> CycleRecord | None:
    """A record line, or None for a line a killed run left half-written."""
    try:
        return record_from_dict(json.loads(line))
    except (ValueError, KeyError, TypeError):
        return None
