"""Benchmarks of the sweep harness (``recovlm bench``); results go into docs/benchmarks.md (sweep harness section).

    .venv/bin/python benchmarks/bench_harness.py                 # all three
    .venv/bin/python benchmarks/bench_harness.py throughput      # concurrent model calls
    .venv/bin/python benchmarks/bench_harness.py paper-reference # configs/paper.yaml, reference only
    .venv/bin/python benchmarks/bench_harness.py memory --episodes 100

1. throughput: requests/s through RateLimitedClient -> OpenAIClient (the real SDK) -> the fake
   OpenAI-compatible server of the tests with a fixed latency (500 ms per request), at
   concurrency 1, 8 and 32, against the ideal concurrency / latency.
2. paper-reference: wall time of ``recovlm bench paper --policies reference`` (the registered
   tasks, 10 episodes each, frames on).
3. memory: RSS of the process sampled after every episode over a long in-process sweep.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


_SERVER = """
import sys, time
sys.path.insert(0, {root!r})
from tests.conftest_servers import Reply, chat_reply, make_openai_server
server = make_openai_server()
reply = chat_reply('{{"action": "up"}}')
server.default = Reply(status=reply.status, body=reply.body, delay_s={latency})
print(server.url, flush=True)
sys.stdin.read()
"""


def throughput(latency_s: float = 0.5, levels=(1, 8, 32), per_worker: int = 6) -> list[dict]:
    """The fake server runs in its own process, so its threads do not share our GIL."""
    from recovlm.eval.ratelimit import RateLimitedClient
    from recovlm.vlm.base import Message
    from recovlm.vlm.openai_backend import OpenAIClient

    proc = subprocess.Popen([sys.executable, "-c", _SERVER.format(root=str(ROOT), latency=latency_s)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    url = proc.stdout.readline().strip()
    rows = []
    try:
        for c in levels:
            client = RateLimitedClient(OpenAIClient("gpt-4o", base_url=url + "/v1", api_key="k"),
                                       rpm=100_000, tpm=10**9)
            n = c * per_worker
            msgs = [Message.user("where is the cube relative to the goal?")]
            with ThreadPoolExecutor(c) as pool:  # warm the connection pool
                list(pool.map(lambda _: client.complete(msgs), range(c)))
                t0 = time.perf_counter()
                list(pool.map(lambda _: client.complete(msgs), range(n)))
                wall = time.perf_counter() - t0
            ideal = c / latency_s
            rows.append({"concurrency": c, "requests": n, "wall_s": wall, "rps": n / wall,
                         "ideal_rps": ideal, "efficiency": (n / wall) / ideal})
    finally:
        proc.stdin.close()
        proc.wait(timeout=10)
    return rows


def paper_reference(workers: int = 2) -> dict:
    out = Path(tempfile.mkdtemp(prefix="bench-paper-ref-"))
    cmd = [sys.executable, "-m", "recovlm.cli", "bench", "paper", "--policies", "reference",
           "--workers", str(workers), "--out", str(out)]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    if proc.returncode:
        raise SystemExit(proc.stderr)
    import json
    status = json.loads((out / "status.json").read_text())
    shutil.rmtree(out, ignore_errors=True)
    return {"workers": workers, "wall_s": wall, "episodes": status["episodes_run"],
            "cells": len(status["complete"]), "skipped": len(status["skipped"])}


def memory(episodes: int = 100) -> dict:
    from recovlm.eval.bench import BenchOptions, run_bench
    from recovlm.eval.config import load_plan

    tmp = Path(tempfile.mkdtemp(prefix="bench-mem-"))
    cfg = tmp / "cfg.yaml"
    cfg.write_text(f"name: mem\nepisodes: {episodes}\ngroups:\n  - tasks: [target-reach]\n"
                   "    policies: [reference]\n")
    samples: list[float] = []
    t0 = time.perf_counter()
    run_bench(load_plan(cfg), tmp / "out", BenchOptions(workers=1),
              on_episode=lambda k, r: samples.append(rss_mb()))
    wall = time.perf_counter() - t0
    shutil.rmtree(tmp, ignore_errors=True)
    tenth = max(1, len(samples) // 10)
    return {"episodes": len(samples), "wall_s": wall, "rss_first_mb": samples[0],
            "rss_after_10pct_mb": samples[tenth - 1], "rss_last_mb": samples[-1],
            "rss_max_mb": max(samples),
            "growth_after_warmup_mb": samples[-1] - samples[tenth - 1]}


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, {platform.system()}"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("what", nargs="*", default=["throughput", "paper-reference", "memory"])
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--latency", type=float, default=0.5)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    print(f"machine: {machine()}")
    if "throughput" in args.what:
        print(f"\nthroughput, {args.latency * 1000:.0f} ms per request")
        print("| concurrency | requests | wall (s) | req/s | ideal req/s | of ideal |")
        print("|---|---|---|---|---|---|")
        for r in throughput(args.latency):
            print(f"| {r['concurrency']} | {r['requests']} | {r['wall_s']:.2f} | {r['rps']:.1f} | "
                  f"{r['ideal_rps']:.1f} | {r['efficiency']:.2f} |")
    if "paper-reference" in args.what:
        r = paper_reference(args.workers)
        print(f"\npaper.yaml, reference only, --workers {r['workers']}: {r['episodes']} episodes in "
              f"{r['cells']} cells ({r['skipped']} cells skipped) in {r['wall_s']:.1f} s")
    if "memory" in args.what:
        r = memory(args.episodes)
        print(f"\nmemory over {r['episodes']} episodes ({r['wall_s']:.0f} s): RSS first "
              f"{r['rss_first_mb']:.0f} MB, after 10% {r['rss_after_10pct_mb']:.0f} MB, last "
              f"{r['rss_last_mb']:.0f} MB, max {r['rss_max_mb']:.0f} MB; growth after warm-up "
              f"{r['growth_after_warmup_mb']:+.1f} MB")


if __name__ == "__main__":
    main()
