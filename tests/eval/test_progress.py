"""Long work is not silent off a terminal: plain progress lines, flushed as they happen."""

from __future__ import annotations

import io
import os
import subprocess
import sys
from pathlib import Path

from rich.console import Console

from recovlm.eval.progress import BarProgress, PlainProgress, progress_for

SRC = str(Path(__file__).resolve().parents[2] / "src")


def _popen(args: list[str]) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("FORCE_COLOR", None)
    env.pop("TTY_COMPATIBLE", None)
    return subprocess.Popen([sys.executable, "-m", "recovlm.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=env)


def _lines_as_they_come(proc: subprocess.Popen) -> list[tuple[str, bool]]:
    """Every line with whether the process was still running when the line arrived."""
    got = []
    for line in proc.stdout:
        got.append((line.rstrip("\n"), proc.poll() is None))
    proc.wait(timeout=300)
    return got


def test_bench_into_a_pipe_prints_a_line_per_cell_while_it_runs(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("name: p\nepisodes: 3\ngroups:\n  - tasks: [target-reach, rotation]\n"
                   "    policies: [reference]\n")
    proc = _popen(["bench", str(cfg), "--out", str(tmp_path / "o"), "--no-frames"])
    got = _lines_as_they_come(proc)
    assert proc.returncode == 0, "\n".join(t for t, _ in got)[-2000:]
    text = [t for t, _ in got]
    assert "bench: 6 to run, in 2 cells" in text
    cell_lines = [(t, live) for t, live in got if t.startswith("bench: cell ")]
    assert [t.split()[2] for t, _ in cell_lines] == ["target-reach__reference__-__-",
                                                     "rotation__reference__-__-"]
    assert "3/6 done" in cell_lines[0][0] and "6/6 done" in cell_lines[1][0]
    assert cell_lines[0][1], "the first cell's line came only when the process had ended"
    assert any(t.startswith("bench: 5/6 done") for t in text)  # every 5 episodes
    assert not any("\u2501" in t for t in text)  # no progress bar drawn into the pipe


def test_run_into_a_pipe_prints_every_few_episodes(tmp_path):
    proc = _popen(["run", "target-reach", "--episodes", "6", "--no-frames", "--out",
                   str(tmp_path / "r")])
    got = _lines_as_they_come(proc)
    assert proc.returncode == 0, "\n".join(t for t, _ in got)[-2000:]
    lines = [(t, live) for t, live in got if t.startswith("target-reach [reference] episodes: ")]
    assert [t.split(": ", 1)[1].split(",")[0] for t, _ in lines] == ["6 to run", "5/6 done",
                                                                      "6/6 done"]
    assert lines[1][1]  # printed while the run was still going


def test_plain_progress_counts_cells_and_intervals():
    out = io.StringIO()
    console = Console(file=out, width=200)
    now = [0.0]
    p = PlainProgress(console, "x", every=2, clock=lambda: now[0])
    p.start(5, already=1, cells={"a": 2, "b": 2, "done-before": 0})
    for cell in ("a", "a", "b", "b"):
        now[0] += 1.5
        p.advance(cell)
    # time left from the rate of this run (the one already done not counted): 3 left at 1.5 s each...
    assert out.getvalue().splitlines() == [
        "x: 4 to run, 1 already done, in 2 cells",
        "x: 2/5 done, 2 s, ~4 s left (cell a)",
        "x: cell a done (2 run; cell 1/2), 3/5 done, 3 s, ~3 s left",
        "x: 4/5 done, 4 s, ~2 s left (cell b)",
        "x: cell b done (2 run; cell 2/2), 5/5 done, 6 s"]


def test_progress_counts_model_calls_tokens_and_cost_from_the_records():
    out = io.StringIO()
    now = [0.0]
    p = PlainProgress(Console(file=out, width=200), "x", every=1, clock=lambda: now[0])
    p.start(2)
    q = {"input_tokens": 100, "output_tokens": 20, "cost_usd": 0.004}
    now[0] = 2.0
    p.advance(record={"episode": 0, "metrics": {},  # an episode
                      "steps": [{"queries": [q, q]}, {"queries": [q]}]})
    now[0] = 4.0
    p.advance(record={"trial": "t", "metrics": {}, "turns": [q]})  # a trial: a call per turn
    lines = out.getvalue().splitlines()
    assert lines[1] == "x: 1/2 done, 2 s, ~2 s left; 3 calls (1.5/s), 360 tokens, $0.01"
    assert lines[2] == "x: 2/2 done, 4 s; 4 calls (1.0/s), 480 tokens, $0.02"


def test_a_resumed_run_counts_what_its_folder_holds(tmp_path):
    out = str(tmp_path / "r")
    first = _popen(["run", "target-reach", "--episodes", "2", "--no-frames", "--out", out])
    assert first.wait(timeout=300) == 0
    proc = _popen(["run", "target-reach", "--episodes", "4", "--no-frames", "--out", out,
                   "--resume"])
    got = [t for t, _ in _lines_as_they_come(proc)]
    assert proc.returncode == 0, "\n".join(got)[-2000:]
    assert "target-reach [reference] episodes: 2 to run, 2 already done" in got
    assert any(t.startswith("target-reach [reference] episodes: 4/4 done") for t in got)


def test_the_bar_keeps_its_label_and_asks_the_operator_with_the_bar_paused(monkeypatch):
    out = io.StringIO()
    console = Console(file=out, force_terminal=True, width=200)
    bar = BarProgress(console, "grasp-1d [reference] on kinova")
    seen = []
    monkeypatch.setattr(console, "input", lambda prompt: seen.append(
        (prompt, bar.progress.live.is_started)) or "")
    with bar:
        bar.start(3, already=1)
        bar.advance(record={"trial": "t", "metrics": {}, "turns": [
            {"input_tokens": 5, "output_tokens": 5, "cost_usd": 0.0}]})
        bar.ask("set the scene, then press Enter ")
        assert bar.progress.live.is_started  # back after the answer
    assert seen == [("set the scene, then press Enter ", False)]
    text = out.getvalue()
    assert "grasp-1d [reference] on kinova" in text and "2/3" in text and "1 call (" in text


def test_a_terminal_gets_the_bar_and_a_pipe_the_lines():
    assert isinstance(progress_for(Console(file=io.StringIO()), "x"), PlainProgress)
    assert isinstance(progress_for(Console(file=io.StringIO(), force_terminal=True), "x"),
                      BarProgress)


def test_task_level_run_into_a_pipe_prints_progress_lines(tmp_path):
    """`run lego-pick` off a terminal: a start line, then a line every 5 trials while it runs."""
    proc = _popen(["run", "lego-pick", "--episodes", "1", "--out", str(tmp_path / "t")])
    got = _lines_as_they_come(proc)
    assert proc.returncode == 0, "\n".join(t for t, _ in got)[-2000:]
    lines = [(t, live) for t, live in got if t.startswith("lego-pick [reference] trials: ")]
    counts = [t.split(": ", 1)[1].split(",")[0] for t, _ in lines]
    assert counts[0] == "15 to run"  # (4 failure types + success) x 3 structure sets x 1 seed
    assert counts[1:] == ["5/15 done", "10/15 done", "15/15 done"]
    assert lines[1][1], "the first progress line came only when the process had ended"


def test_the_plain_lines_say_how_many_jobs_are_in_flight():
    """Told how many jobs the executor runs at once, the lines count those in flight: as
    many as the slots while that many are left, then what is left."""
    from recovlm.eval.progress import PlainProgress

    lines = []

    class Console:
        def print(self, text, **kw):
            lines.append(text)

    clock = iter(range(100))
    p = PlainProgress(Console(), "x", every=1, clock=lambda: float(next(clock)))
    p.start(5)
    p.running(4)
    for _ in range(5):
        p.advance()
    assert [ln.split(", ")[1] for ln in lines[1:]] == ["4 in flight", "3 in flight",
                                                       "2 in flight", "1 in flight", "5 s"]
