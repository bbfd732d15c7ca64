"""Rich progress bars on stderr (keeps `--json` on stdout clean); any layer may use them."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

console = Console(stderr=True)


@contextmanager
def progress_bar(description: str, total: int) -> Iterator:
    """A context giving ``progress()``: call it once per finished unit of work (every
    ``progress`` callback of the package)."""
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), console=console, transient=False) as bar:
        task = bar.add_task(description, total=total)
        yield lambda n=1: bar.advance(task, n)


def text_table(title: str, columns: tuple[str, ...], rows: list[tuple[str, ...]]) -> Any:
    """A Rich table of text ``rows`` under ``columns``, for the console."""
    from rich.table import Table

    table = Table(title=title)
    for col in columns:
        table.add_column(col, no_wrap=True)
    for row in rows:
        table.add_row(*row)
    return table
