"""Progress of long work that a log can show: rich's live bar on a terminal, plain lines
otherwise (under ``nohup``, in CI, into a pipe or a file), where a live bar would print
nothing until the end.

Plain lines: one when the work starts, one when each cell is done, and one every ``every``
episodes or trials, each with the count so far and the time elapsed.
"""

from __future__ import annotations

import time
from typing import Any, Callable

PLAIN_EVERY = 5  # episodes (or trials) between two plain progress lines


class PlainProgress:
    """Progress as plain lines on ``console`` (flushed one at a time)."""

    def __init__(self, console: Any, label: str, every: int = PLAIN_EVERY,
                 clock: Callable[[], float] = time.perf_counter):
        self.console, self.label, self.every, self.clock = console, label, max(1, every), clock
        self.total: int | None = None
        self.done = 0
        self.cells: dict[str, int] = {}  # cell -> episodes or trials left at the start
        self.cell_done: dict[str, int] = {}
        self.t0 = clock()

    def _line(self, text: str) -> None:
        self.console.print(f"{self.label}: {text}", markup=False, highlight=False,
                           soft_wrap=True)

    def _count(self) -> str:
        of = f"/{self.total}" if self.total is not None else ""
        return f"{self.done}{of} done, {self.clock() - self.t0:.0f} s"

    def start(self, total: int | None, already: int = 0, cells: dict[str, int] | None = None
              ) -> None:
        self.total, self.done = total, already
        self.cells = {k: n for k, n in (cells or {}).items() if n > 0}
        parts = [f"{total - already} to run" if total is not None else "started"]
        if already:
            parts.append(f"{already} already done")
        if self.cells:
            parts.append(f"in {len(self.cells)} cells")
        self._line(", ".join(parts))

    def advance(self, cell: str | None = None) -> None:
        self.done += 1
        if cell in self.cells:
            self.cell_done[cell] = self.cell_done.get(cell, 0) + 1
            if self.cell_done[cell] == self.cells[cell]:
                finished = sum(1 for k, n in self.cells.items() if self.cell_done.get(k) == n)
                self._line(f"cell {cell} done ({self.cells[cell]} run; cell {finished}/"
                           f"{len(self.cells)}), {self._count()}")
                return
        if self.done % self.every == 0 or self.done == self.total:
            self._line(self._count() + (f" (cell {cell})" if cell else ""))

    def __enter__(self) -> "PlainProgress":
        return self

    def __exit__(self, *exc: Any) -> None:
        return None


class BarProgress:
    """rich's live progress bar (a terminal only)."""

    def __init__(self, console: Any, label: str):
        from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                                   TimeElapsedColumn)

        self.progress = Progress(TextColumn(label), BarColumn(), MofNCompleteColumn(),
                                 TimeElapsedColumn(), console=console)
        self.label = label
        self.bar: Any = None

    def start(self, total: int | None, already: int = 0, cells: dict[str, int] | None = None
              ) -> None:
        self.bar = self.progress.add_task(self.label, total=total, completed=already)

    def advance(self, cell: str | None = None) -> None:
        if self.bar is not None:
            self.progress.advance(self.bar)

    def __enter__(self) -> "BarProgress":
        self.progress.__enter__()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.progress.__exit__(*exc)


def progress_for(console: Any, label: str, every: int = PLAIN_EVERY) -> PlainProgress | BarProgress:
    """A live bar when ``console`` writes to a terminal, plain lines when it does not."""
    return BarProgress(console, label) if console.is_terminal else PlainProgress(console, label, every)
