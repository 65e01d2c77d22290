"""The same seeds give the same episodes: a sweep over every motion task (the reference
controller and the literal answerer behind the paper's full strategy) and task-level trials
of both suites (the reference recoverer), compared record by record with a golden file made
by the code before a refactor.

A refactor must keep this green. A change that is meant to change episodes regenerates the
golden file on purpose, and says so in its commit::

    PYTHONPATH=src python tests/eval/test_pin_episodes.py --write

Timing fields (wall clock, latency, waits) are left out, paths into the task-level trial
cache are written relative to it (``<trials>/...``, so the pin holds on a machine whose cache
is elsewhere), and floats are compared to a relative 1e-6, so that the pin holds across CPUs
whose last bits of physics differ.
"""

from __future__ import annotations

import gzip
import json
import math
import sys
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
CONFIG = HERE / "golden" / "pin_sweep.yaml"
GOLDEN = HERE / "golden" / "pin_sweep.json.gz"

#: fields that measure time, not behaviour
TIMING_FIELDS = frozenset({"wall_s", "latency_s", "trial_generation_s", "retry_wait_s",
                           "waited_s", "last_latency_s"})


def _strip(value: Any, trials: str) -> Any:
    if isinstance(value, dict):
        return {k: _strip(v, trials) for k, v in value.items() if k not in TIMING_FIELDS}
    if isinstance(value, list):
        return [_strip(v, trials) for v in value]
    if isinstance(value, str) and value.startswith(trials):
        return "<trials>" + value[len(trials):]
    return value


def _order(record: dict[str, Any]) -> tuple:
    # episodes land in the order they finish (threads); compare them by identity
    return (record.get("episode", -1), str(record.get("trial", "")), record.get("repeat", 0))


def sweep_records(out: Path) -> dict[str, list[dict[str, Any]]]:
    """Run the pin sweep into ``out`` through the command line; its records per cell."""
    from typer.testing import CliRunner

    from recovlm.cli import app
    from recovlm.tasklevel.trials import cache_dir

    result = CliRunner().invoke(app, ["bench", str(CONFIG), "--out", str(out)])
    assert result.exit_code == 0, result.output[-3000:]
    cells = {}
    for log in sorted(out.glob("*/episodes.jsonl")):
        rows = [json.loads(line) for line in log.read_text(encoding="utf-8").splitlines()]
        cells[log.parent.name] = [_strip(r, str(cache_dir())) for r in sorted(rows, key=_order)]
    return cells


def first_difference(got: Any, want: Any, path: str = "", rel_tol: float = 1e-6) -> str | None:
    """Where ``got`` first differs from ``want`` (floats to ``rel_tol``), or None."""
    if isinstance(want, dict) and isinstance(got, dict):
        for k in sorted(set(want) | set(got)):
            if k not in got or k not in want:
                return f"{path}.{k}: {'missing' if k not in got else 'unexpected'}"
            d = first_difference(got[k], want[k], f"{path}.{k}", rel_tol)
            if d:
                return d
        return None
    if isinstance(want, list) and isinstance(got, list):
        if len(got) != len(want):
            return f"{path}: {len(got)} items, golden {len(want)}"
        for i, (g, w) in enumerate(zip(got, want)):
            d = first_difference(g, w, f"{path}[{i}]", rel_tol)
            if d:
                return d
        return None
    if (isinstance(want, float) or isinstance(got, float)) and not isinstance(want, bool) \
            and isinstance(want, (int, float)) and isinstance(got, (int, float)):
        return None if math.isclose(got, want, rel_tol=rel_tol, abs_tol=1e-3 * rel_tol) else \
            f"{path}: {got!r}, golden {want!r}"
    return None if got == want else f"{path}: {str(got)[:200]!r}, golden {str(want)[:200]!r}"


def test_the_pin_sweep_gives_the_golden_episodes(tmp_path, trials_root):
    # trials_root: the session's private trial cache, never the user's
    want = json.loads(gzip.decompress(GOLDEN.read_bytes()))
    got = sweep_records(tmp_path / "pin")
    assert sorted(got) == sorted(want)
    assert sum(len(v) for v in want.values()) == 41  # 31 episodes and 10 trials
    for cell in want:
        diff = first_difference(got[cell], want[cell], cell)
        assert diff is None, f"the episodes changed: {diff}"


def test_first_difference_finds_a_changed_action_and_tolerates_float_noise():
    rec = {"steps": [{"action": "up", "metrics": {"d": 0.1}}]}
    assert first_difference(rec, rec) is None
    noisy = {"steps": [{"action": "up", "metrics": {"d": 0.1 + 1e-12}}]}
    assert first_difference(noisy, rec) is None
    moved = {"steps": [{"action": "down", "metrics": {"d": 0.1}}]}
    assert first_difference(moved, rec) == ".steps[0].action: 'down', golden 'up'"
    assert first_difference({"steps": []}, rec) == ".steps: 0 items, golden 1"
    assert "0.2" in first_difference({"steps": [{"action": "up", "metrics": {"d": 0.2}}]}, rec)


if __name__ == "__main__" and sys.argv[1:] == ["--write"]:
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        cells = sweep_records(Path(tmp) / "pin")
    GOLDEN.write_bytes(gzip.compress(json.dumps(cells, sort_keys=True).encode(), mtime=0))
    print(f"wrote {GOLDEN} ({sum(len(v) for v in cells.values())} records)")
