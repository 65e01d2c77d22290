"""Progress of long work that a log can show: rich's live bar on a terminal, plain lines
otherwise (under ``nohup``, in CI, into a pipe or a file), where a live bar would print
nothing until the end.

Plain lines: one when the work starts, one when each cell is done, and one every ``every``
episodes or trials, each with the count so far, the time elapsed and left, and (once a model
has been called) the model calls, their rate, the tokens and the cost so far, read from the
records as they land. A resumed run counts what its folder already holds. A question for the
operator (:meth:`BarProgress.ask`) is asked with the live bar paused, so it shows and waits.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Callable

PLAIN_EVERY = 5  # episodes (or trials) between two plain progress lines


@dataclass
class Usage:
    """Model calls, tokens and dollars of the records landed so far."""

    calls: int = 0
    tokens: int = 0
    cost_usd: float = 0.0

    def add(self, record: dict[str, Any] | None) -> None:
        """Count a record's model calls as the costs table does
        (:meth:`recovlm.eval.records.Record.calls`: an episode's queries, a trial's turns
        and its judge's call)."""
        if not record:
            return
        from recovlm.eval.records import Record, check_record

        typed = check_record(record)
        for call in typed.calls() if isinstance(typed, Record) else []:
            self.calls += 1
            self.tokens += call.input_tokens + call.output_tokens
            self.cost_usd += call.cost_usd or 0.0

    def text(self, elapsed_s: float) -> str:
        if not self.calls:
            return ""
        rate = self.calls / elapsed_s if elapsed_s > 0 else 0.0
        return (f"{self.calls} call{'s' if self.calls != 1 else ''} ({rate:.1f}/s), {self.tokens:,} tokens, "
                f"${self.cost_usd:.2f}")


def in_flight(slots: int | None, total: int | None, done: int) -> int | None:
    """Jobs in flight: an executor that runs ``slots`` at once starts one as soon as one
    ends, so while that many are left, that many run (None: not told its slots or total)."""
    if slots is None or total is None:
        return None
    return min(slots, total - done)


class PlainProgress:
    """Progress as plain lines on ``console`` (flushed one at a time)."""

    def __init__(self, console: Any, label: str, every: int = PLAIN_EVERY,
                 clock: Callable[[], float] = time.perf_counter):
        self.console, self.label, self.every, self.clock = console, label, max(1, every), clock
        self.total: int | None = None
        self.done = 0
        self.cells: dict[str, int] = {}  # cell -> episodes or trials left at the start
        self.cell_done: dict[str, int] = {}
        self.already = 0
        self.usage = Usage()
        self.t0 = clock()
        self.slots: int | None = None  # jobs the executor runs at once (None: not told)

    def running(self, slots: int) -> None:
        """The executor runs up to ``slots`` jobs at once: while that many or more are left,
        that many are in flight (it starts a job as soon as a slot frees)."""
        self.slots = max(1, slots)

    def in_flight(self) -> int | None:
        return in_flight(self.slots, self.total, self.done)

    def _line(self, text: str) -> None:
        self.console.print(f"{self.label}: {text}", markup=False, highlight=False,
                           soft_wrap=True)

    def _count(self) -> str:
        of = f"/{self.total}" if self.total is not None else ""
        elapsed = self.clock() - self.t0
        ran = self.done - self.already
        left = ""
        if self.total is not None and 0 < ran and self.done < self.total:
            left = f", ~{(self.total - self.done) * elapsed / ran:.0f} s left"
        usage = self.usage.text(elapsed)
        flying = self.in_flight()
        flight = f", {flying} in flight" if flying else ""
        return (f"{self.done}{of} done{flight}, {elapsed:.0f} s{left}"
                + (f"; {usage}" if usage else ""))

    def start(self, total: int | None, already: int = 0, cells: dict[str, int] | None = None
              ) -> None:
        self.total, self.done, self.already = total, already, already
        self.t0 = self.clock()
        self.cells = {k: n for k, n in (cells or {}).items() if n > 0}
        parts = [f"{total - already} to run" if total is not None else "started"]
        if already:
            parts.append(f"{already} already done")
        if self.cells:
            parts.append(f"in {len(self.cells)} cells")
        self._line(", ".join(parts))

    def advance(self, cell: str | None = None, record: dict[str, Any] | None = None) -> None:
        self.done += 1
        self.usage.add(record)
        if cell in self.cells:
            self.cell_done[cell] = self.cell_done.get(cell, 0) + 1
            if self.cell_done[cell] == self.cells[cell]:
                finished = sum(1 for k, n in self.cells.items() if self.cell_done.get(k) == n)
                self._line(f"cell {cell} done ({self.cells[cell]} run; cell {finished}/"
                           f"{len(self.cells)}), {self._count()}")
                return
        if self.done % self.every == 0 or self.done == self.total:
            self._line(self._count() + (f" (cell {cell})" if cell else ""))

    def ask(self, prompt: str) -> str:
        """A question for the operator, answered on the console."""
        return self.console.input(prompt)

    def __enter__(self) -> "PlainProgress":
        return self

    def __exit__(self, *exc: Any) -> None:
        return None


class BarProgress:
    """rich's live progress bar (a terminal only): done of total, time elapsed and left, and
    the model calls, their rate, tokens and cost so far."""

    def __init__(self, console: Any, label: str):
        from rich.markup import escape
        from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                                   TimeElapsedColumn, TimeRemainingColumn)

        # the label is text, not markup: "target-reach [reference] episodes" keeps its policy
        self.progress = Progress(TextColumn(escape(label)), BarColumn(), MofNCompleteColumn(),
                                 TextColumn("{task.fields[flight]}"),
                                 TimeElapsedColumn(), TimeRemainingColumn(),
                                 TextColumn("{task.fields[usage]}"), console=console)
        self.label = label
        self.bar: Any = None
        self.usage = Usage()
        self.t0 = time.perf_counter()
        self.slots: int | None = None
        self.total: int | None = None
        self.done = 0

    def running(self, slots: int) -> None:
        """As :meth:`PlainProgress.running`: the bar shows the jobs in flight."""
        self.slots = max(1, slots)
        self._update(0)

    def _flight(self) -> str:
        n = in_flight(self.slots, self.total, self.done)
        return f"{n} in flight" if n else ""

    def _update(self, advance: int) -> None:
        if self.bar is not None:
            self.progress.update(self.bar, advance=advance, flight=self._flight(),
                                 usage=self.usage.text(time.perf_counter() - self.t0))

    def start(self, total: int | None, already: int = 0, cells: dict[str, int] | None = None
              ) -> None:
        self.t0 = time.perf_counter()
        self.total, self.done = total, already
        self.bar = self.progress.add_task(self.label, total=total, completed=already, usage="",
                                          flight="")

    def advance(self, cell: str | None = None, record: dict[str, Any] | None = None) -> None:
        self.usage.add(record)
        self.done += 1
        self._update(1)

    def ask(self, prompt: str) -> str:
        """A question for the operator: the live bar stops while it is asked (else it would
        redraw over the prompt), and comes back after the answer."""
        self.progress.stop()
        try:
            return self.progress.console.input(prompt)
        finally:
            self.progress.start()

    def __enter__(self) -> "BarProgress":
        self.progress.__enter__()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.progress.__exit__(*exc)


def progress_for(console: Any, label: str, every: int = PLAIN_EVERY) -> PlainProgress | BarProgress:
    """A live bar when ``console`` writes to a terminal, plain lines when it does not."""
    return BarProgress(console, label) if console.is_terminal else PlainProgress(console, label, every)
