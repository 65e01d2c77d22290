"""Task-level cells with a model: wall time of a lego-pick VLM cell against a stand-in
OpenAI-compatible server that answers after a fixed latency, at ``--max-concurrency`` 1 and 8,
and whether the two runs wrote the same records (issue 27). Results go into
docs/benchmarks.md (sweep harness section).

    .venv/bin/python benchmarks/bench_tasklevel_concurrency.py [--latency 0.5] [--seeds 2]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

_SERVER = """
import json, sys, time
sys.path.insert(0, {root!r})
from tests.conftest_servers import make_openai_server
from tests.eval.test_tasklevel_bench import schema_answer
server = make_openai_server()
def answer(req):
    time.sleep({latency})
    return schema_answer(req)
server.default = answer
print(server.url, flush=True)
sys.stdin.read()
"""

CONFIG = """
name: tl-concurrency
episodes: {seeds}
seed: 0
save_frames: false
groups:
  - tasks: [lego-pick]
    policies: [vlm]
    strategies: [decomposed]
    models: ["openai:test-model"]
    options: {{structure_sets: [single], judge: rule}}
"""
CELL = "lego-pick__vlm__decomposed__openai-test-model"


def _comparable(path: Path) -> list[str]:
    out = []
    for line in path.read_text().splitlines():
        r = json.loads(line)
        out.append(json.dumps([r["trial"], r["metrics"], r["summary"],
                               [t["answer"] for t in r["turns"]]], sort_keys=True))
    return sorted(out)  # the log holds them as they finished


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--latency", type=float, default=0.5)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--levels", default="1,8")
    args = ap.parse_args()
    proc = subprocess.Popen([sys.executable, "-c", _SERVER.format(root=str(ROOT), latency=args.latency)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    url = proc.stdout.readline().strip()
    rows, records = [], {}
    try:
        with tempfile.TemporaryDirectory() as tmp:
            cfg = Path(tmp) / "cfg.yaml"
            cfg.write_text(CONFIG.format(seeds=args.seeds))
            # trials rendered once beforehand, so both runs time the model calls and grading
            subprocess.run([sys.executable, "-m", "recovlm", "bench", str(cfg), "--out",
                            f"{tmp}/warm", "--base-url", url + "/v1", "--max-concurrency", "8"],
                           check=True, capture_output=True, env={**os.environ, "COLUMNS": "200"})
            for level in [int(x) for x in args.levels.split(",")]:
                out = Path(tmp) / f"c{level}"
                t0 = time.perf_counter()
                subprocess.run([sys.executable, "-m", "recovlm", "bench", str(cfg), "--out",
                                str(out), "--base-url", url + "/v1", "--max-concurrency",
                                str(level)], check=True, capture_output=True,
                               env={**os.environ, "COLUMNS": "200"})
                wall = time.perf_counter() - t0
                records[level] = _comparable(out / CELL / "episodes.jsonl")
                rows.append((level, len(records[level]), wall))
    finally:
        proc.stdin.close()
        proc.wait(timeout=10)
    base = rows[0][2]
    print(f"`python benchmarks/bench_tasklevel_concurrency.py --latency {args.latency} "
          f"--seeds {args.seeds}` on {platform.node()} ({os.cpu_count()} cores, "
          f"{platform.python_version()}), server latency {args.latency} s\n")
    print("| --max-concurrency | trials | wall (s) | speed-up |\n|---|---|---|---|")
    for level, n, wall in rows:
        print(f"| {level} | {n} | {wall:.1f} | {base / wall:.2f}x |")
    same = all(r == records[rows[0][0]] for r in records.values())
    print(f"\nrecords equal across levels (trial, metrics, summary, answers): {same}")


if __name__ == "__main__":
    main()
