"""Throughput of ``recovlm bench --executor ray`` on a two-node Ray cluster on this machine
against the local executor, in the same run; results go into docs/benchmarks.md (sweep
harness section, "Ray executor").

    .venv/bin/python benchmarks/bench_ray_executor.py [--episodes 32] [--repeats 3]

The workload is model-bound by design: ``target-reach`` with the ``vlm`` policy
(``recovlm_relative``, one query a step, 20 steps) against the tests' OpenAI-compatible
server in its own process, answering every request after 500 ms ("up": the episode runs to its
step limit), at ``--max-concurrency 32``. Local: ``--workers 2`` (2 processes x 16 episode
threads). Ray: a two-node cluster (``ray start --head`` + ``ray start --address``, 1 CPU each;
2 simulator actors x 16 threads, model calls capped at 32 by the cluster's limit actor). The
two are run alternately, ``repeats`` times each; the figure is model calls per second of the
sweep's wall time (``BenchResult.wall_s``: actors or worker processes started, episodes, the
tables), its median, and the ratio Ray / local. The cluster's own start (about 20 s here) is
not counted: a cluster is started once for many sweeps.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

_SERVER = """
import sys
sys.path.insert(0, {root!r})
from tests.conftest_servers import Reply, chat_reply, make_openai_server
server = make_openai_server()
server.counted = 0
reply = chat_reply('{{"action": "up"}}')
server.default = Reply(status=reply.status, body=reply.body, delay_s={latency})
print(server.url, flush=True)
sys.stdin.read()
"""

CONFIG = """
name: ray-throughput
episodes: {episodes}
seed: 0
save_frames: false
base_url: {url}/v1
groups:
  - tasks: [target-reach]
    policies: [vlm]
    strategies: [recovlm_relative]
    models: ["openai:fake"]
"""


def sweep(cfg: Path, out: Path, executor: str) -> tuple[float, int]:
    """(wall seconds, model calls) of one sweep into a fresh ``out``."""
    from recovlm.eval.bench import run_bench
    from recovlm.eval.config import load_plan
    from recovlm.eval.options import BenchOptions

    shutil.rmtree(out, ignore_errors=True)
    opts = BenchOptions(workers=2, max_concurrency=32, executor=executor)
    res = run_bench(load_plan(str(cfg)), out, opts)
    assert not res.errors, res.errors
    calls = sum(s.get("queries", 0) for s in res.cells.values())
    if not calls:  # older summaries: count the steps' queries
        import json
        calls = sum(len(st["queries"]) for log in out.glob("*/episodes.jsonl")
                    for line in log.read_text().splitlines()
                    for st in json.loads(line)["steps"])
    return res.wall_s, calls


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=32)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--latency", type=float, default=0.5)
    args = ap.parse_args()
    os.environ.setdefault("OPENAI_API_KEY", "sk-bench-not-a-key")
    os.environ.setdefault("PYTHONPATH", str(ROOT / "src"))
    proc = subprocess.Popen([sys.executable, "-c", _SERVER.format(root=str(ROOT),
                                                                  latency=args.latency)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    url = proc.stdout.readline().strip()
    tmp = Path(tempfile.mkdtemp(prefix="bench-ray-"))
    cfg = tmp / "cfg.yaml"
    cfg.write_text(CONFIG.format(episodes=args.episodes, url=url))
    import ray

    from tests.raycluster import TwoNodeCluster

    rates: dict[str, list[float]] = {"local": [], "ray": []}
    try:
        with TwoNodeCluster(cpus_per_node=1) as cluster:
            cluster.connect(nodes=2)
            try:
                for r in range(args.repeats):
                    for name in ("local", "ray"):
                        wall, calls = sweep(cfg, tmp / f"{name}{r}", name)
                        rates[name].append(calls / wall)
                        print(f"{name} #{r}: {calls} calls in {wall:.1f} s = "
                              f"{calls / wall:.1f} calls/s", flush=True)
            finally:
                ray.shutdown()
    finally:
        proc.stdin.close()
        proc.wait(timeout=10)
        shutil.rmtree(tmp, ignore_errors=True)
    med = {k: statistics.median(v) for k, v in rates.items()}
    print(f"\nmachine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, {time.strftime('%Y-%m-%d')}")
    print("| executor | runs | calls/s (median) | range |\n|---|---|---|---|")
    for k, v in rates.items():
        print(f"| {k} | {len(v)} | {med[k]:.1f} | {min(v):.1f}-{max(v):.1f} |")
    print(f"\nratio ray / local: {med['ray'] / med['local']:.2f}")


if __name__ == "__main__":
    main()
