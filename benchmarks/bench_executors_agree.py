"""Do the local and the Ray executor write the same sweep? Run one config with each and compare.

Usage: python benchmarks/bench_executors_agree.py CONFIG [--policies reference] [--out DIR]
       [--address auto] [--shared-trials]   (Markdown for docs/benchmarks.md on stdout)

Both runs go through the real CLI (``recovlm bench CONFIG --executor local|ray``) into
``DIR/local`` and ``DIR/ray``; then every record file of every cell (episodes, trials,
summaries) is read back and compared field by field, leaving out only what measures time
(wall clock, latency) and what says where an answer came from (cache hit or not). Any other
difference is printed: it is an executor bug. Each run renders its Lego trials and executes
their plans afresh, in a trial cache of its own (``DIR/trials-local``, ``DIR/trials-ray``; the
two paths are read as one), unless ``--shared-trials`` lets both use the user's cache.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

#: fields that measure time or say where an answer came from: the only ones allowed to differ
VOLATILE = {"wall_s", "latency_s", "seconds", "elapsed_s", "started", "finished", "started_at",
            "finished_at", "created", "cached", "http_attempts", "executor", "address",
            "duration_s", "time_s", "timestamp", "out", "out_dir", "host", "pid",
            "trial_generation_s", "generation_s_per_trial"}


def strip(obj):
    if isinstance(obj, dict):
        return {k: strip(v) for k, v in obj.items() if k not in VOLATILE}
    if isinstance(obj, list):
        return [strip(v) for v in obj]
    return obj


def records(folder: Path, trials: Path | None = None) -> dict[str, object]:
    """Every JSON and JSONL file under a sweep folder, by relative path (report files and
    frames aside), each JSONL as a sorted list of its stripped records; the run's own trial
    cache ``trials`` is read as ``TRIALS``."""
    out: dict[str, object] = {}

    def load(text: str):
        return strip(json.loads(text.replace(str(trials), "TRIALS") if trials else text))

    for path in sorted(folder.rglob("*")):
        rel = str(path.relative_to(folder))
        if path.suffix == ".jsonl":
            rows = [load(line) for line in path.read_text().splitlines() if line]
            out[rel] = sorted(rows, key=lambda r: json.dumps(r, sort_keys=True))
        elif path.suffix == ".json" and not rel.startswith("report"):
            out[rel] = load(path.read_text())
    return out


def differences(a, b, where: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        found = [f"{where}.{k}: only in {'local' if k in a else 'ray'}"
                 for k in sorted(set(a) ^ set(b))]
        for k in sorted(set(a) & set(b)):
            found += differences(a[k], b[k], f"{where}.{k}")
        return found
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in differences(x, y, f"{where}[{i}]")]
    return [] if a == b else [f"{where}: {str(a)[:80]} != {str(b)[:80]}"]


def run(config: str, out: Path, policies: str, executor: str, address: str | None,
        trials: Path | None) -> float:
    env = dict(os.environ, **({"RECOVLM_TRIALS_DIR": str(trials)} if trials else {}))
    cmd = [sys.executable, "-m", "recovlm", "bench", config, "--out", str(out),
           "--policies", policies, "--executor", executor]
    if address and executor == "ray":
        cmd += ["--address", address]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, env=env)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("config")
    ap.add_argument("--policies", default="reference")
    ap.add_argument("--out", type=Path, default=Path("runs/executors-agree"))
    ap.add_argument("--address")
    ap.add_argument("--shared-trials", action="store_true")
    a = ap.parse_args()
    trials = {ex: None if a.shared_trials else (a.out / f"trials-{ex}").resolve()
              for ex in ("local", "ray")}
    walls = {ex: run(a.config, a.out / ex, a.policies, ex, a.address, trials[ex])
             for ex in ("local", "ray")}
    local, ray = (records(a.out / ex, trials[ex]) for ex in ("local", "ray"))
    diffs = differences(local, ray)
    n_rows = sum(len(v) if isinstance(v, list) else 1 for v in local.values())
    print(f"`python {' '.join(sys.argv)}` on {platform.node()} ({os.cpu_count()} cores, "
          f"Python {platform.python_version()}), {time.strftime('%Y-%m-%d')}:\n")
    print("| executor | wall (s) | record files | records |\n|---|---|---|---|")
    for ex, recs in (("local", local), ("ray", ray)):
        rows = sum(len(v) if isinstance(v, list) else 1 for v in recs.values())
        print(f"| {ex} | {walls[ex]:.0f} | {len(recs)} | {rows} |")
    print(f"\n{len(diffs)} differences over {n_rows} records (timing and cache fields aside)")
    for d in diffs[:40]:
        print(f"- {d}")
    sys.exit(1 if diffs else 0)


if __name__ == "__main__":
    main()
