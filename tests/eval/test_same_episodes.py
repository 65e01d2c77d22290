"""The same seeds give the same episodes, before and after a refactor.

``data/pin.yaml`` (the smoke sweep's reference cells, two literal-answerer VLM cells and a
task-level cell) is run through ``run_bench`` and every record is compared, field by field
except wall-clock times, with ``data/pin_episodes.json``, which was written by the code before
the split of ``eval/bench.py`` (issue 11). A change that alters any action, metric, prompt,
answer or grade fails here and names the cell, the episode and the first differing field.

Regenerate (only for an intended change of behaviour, and say so in the commit):
``PYTHONPATH=src python tests/eval/test_same_episodes.py --write``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

DATA = Path(__file__).resolve().parent / "data"
CONFIG = DATA / "pin.yaml"
GOLDEN = DATA / "pin_episodes.json"
#: fields that are measured, not decided: they differ between runs of the same seed
VOLATILE = frozenset({"latency_s", "retry_wait_s", "wall_s", "trial_generation_s",
                      "record_schema"})


def canonical(value: Any, trials: str = "\0") -> Any:
    """A record without its timings, floats to 9 significant digits (a last-bit libm
    difference is not a different episode), paths into the trial cache ``trials`` relative."""
    if isinstance(value, dict):
        return {k: canonical(v, trials) for k, v in sorted(value.items()) if k not in VOLATILE}
    if isinstance(value, list):
        return [canonical(v, trials) for v in value]
    if isinstance(value, float):
        return float(f"{value:.9g}")
    if isinstance(value, str) and value.startswith(trials):
        return "<trials>" + value[len(trials):]
    return value


def record_id(record: dict[str, Any]) -> str:
    if "episode" in record:
        return f"episode {record['episode']}"
    return f"trial {record['trial']} repeat {record.get('repeat', 0)}"


def run_pin(out: Path) -> dict[str, dict[str, Any]]:
    """cell -> record id -> canonical record, from a fresh sweep of ``pin.yaml``."""
    from recovlm.eval.bench import BenchOptions, run_bench
    from recovlm.eval.config import load_plan
    from recovlm.eval.records import read_episodes
    from recovlm.tasklevel.trials import cache_dir

    result = run_bench(load_plan(str(CONFIG)), out, BenchOptions())
    assert not result.errors, result.errors
    cells: dict[str, dict[str, Any]] = {}
    for log in sorted(out.glob("*/episodes.jsonl")):
        cells[log.parent.name] = {record_id(r): canonical(r, str(cache_dir())) for r in read_episodes(log)}
    return cells


def first_difference(a: Any, b: Any, path: str = "") -> str | None:
    if type(a) is not type(b):
        return f"{path or '.'}: {a!r} != {b!r}"
    if isinstance(a, dict):
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                return f"{path}.{k}: only in {'the golden file' if k in b else 'this run'}"
            diff = first_difference(a[k], b[k], f"{path}.{k}")
            if diff:
                return diff
        return None
    if isinstance(a, list):
        if len(a) != len(b):
            return f"{path}: {len(a)} items != {len(b)}"
        for i, (x, y) in enumerate(zip(a, b)):
            diff = first_difference(x, y, f"{path}[{i}]")
            if diff:
                return diff
        return None
    return None if a == b else f"{path}: {a!r} != {b!r}"


def test_same_seeds_give_the_same_episodes(tmp_path, trials_root):
    golden = json.loads(GOLDEN.read_text(encoding="utf-8"))
    now = run_pin(tmp_path / "pin")
    assert sorted(now) == sorted(golden)
    for cell, records in golden.items():
        assert sorted(now[cell]) == sorted(records), cell
        for rid, record in records.items():
            diff = first_difference(now[cell][rid], record)
            assert diff is None, f"{cell} {rid}: {diff}"


def test_the_comparison_sees_a_changed_action():
    """The check itself can fail: one changed action in a record is reported with its path."""
    golden = json.loads(GOLDEN.read_text(encoding="utf-8"))
    cell = next(c for c in golden if c.startswith("target-reach"))
    record = golden[cell]["episode 0"]
    changed = json.loads(json.dumps(record))
    changed["steps"][0]["action"] = "up" if record["steps"][0]["action"] != "up" else "down"
    assert first_difference(changed, record) == ".steps[0].action: " + \
        f"{changed['steps'][0]['action']!r} != {record['steps'][0]['action']!r}"
    assert canonical({"wall_s": 1.0, "a": 0.1 + 0.2}) == {"a": 0.3}


if __name__ == "__main__" and "--write" in sys.argv:
    import os
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        os.environ.setdefault("RECOVLM_TRIALS_DIR", str(Path(tmp) / "trials"))
        cells = run_pin(Path(tmp) / "pin")
    GOLDEN.write_text(json.dumps(cells, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    print(f"wrote {GOLDEN}: {sum(len(v) for v in cells.values())} records in {len(cells)} cells")
