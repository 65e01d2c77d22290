"""What starting local worker processes costs: the fork server (recovlm's default) against
spawned workers, for a small sweep and for pools started again in one process.

Usage: python benchmarks/bench_worker_start.py [--repeats 5] [--workers 2] [--out FILE]

Each measurement is a fresh Python process (so the fork server's own start is counted) that
runs ``pools`` process pools one after the other, each with ``workers`` workers and one
target-reach reference episode per worker (what a short sweep, or a test, does). Reported:
wall time of the process, and machine-wide CPU seconds over it (read from /proc/stat:
a fork server's workers are not this script's children), median and range of ``repeats``.
Run it on a quiet machine: the CPU figure counts every process.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

CHILD = r"""
import multiprocessing as mp, sys, tempfile
import recovlm.eval.executors.local as local
from recovlm.eval.executors import EpisodeJob, ProcessExecutor
from recovlm.eval.runner import episode_seeds
method, workers, pools = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
if method == "spawn":
    local.worker_context = lambda: mp.get_context("spawn")
out = tempfile.mkdtemp()
for p in range(pools):
    jobs = [EpisodeJob("target-reach__reference__-__-", "target-reach", "reference",
                       {"task": "target-reach"}, i, s, out, False)
            for i, s in enumerate(episode_seeds(p, workers))]
    with ProcessExecutor(workers) as ex:
        ex.submit(jobs)
        assert all(r.ok for r in ex.results())
"""


def _busy_s() -> float:
    with open("/proc/stat") as f:
        v = [int(x) for x in f.readline().split()[1:]]
    return (sum(v) - v[3] - v[4]) / os.sysconf("SC_CLK_TCK")


def measure(method: str, workers: int, pools: int) -> tuple[float, float]:
    b0, t0 = _busy_s(), time.perf_counter()
    subprocess.run([sys.executable, "-c", CHILD, method, str(workers), str(pools)], check=True,
                   stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0, _busy_s() - b0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    rows = ["| pools in one process | start method | wall s (median, range) | CPU s (median, range) |",
            "|---|---|---|---|"]
    for pools in (1, 4):
        for method in ("spawn", "forkserver"):
            got = [measure(method, args.workers, pools) for _ in range(args.repeats)]
            w, c = [g[0] for g in got], [g[1] for g in got]
            rows.append(f"| {pools} | {method} | {statistics.median(w):.2f} ({min(w):.2f}-"
                        f"{max(w):.2f}) | {statistics.median(c):.2f} ({min(c):.2f}-{max(c):.2f}) |")
            print(rows[-1], flush=True)
    text = "\n".join([f"Command: `python benchmarks/bench_worker_start.py --repeats {args.repeats}"
                      f" --workers {args.workers}`  ",
                      f"Machine: {platform.machine()}, {os.cpu_count()} cores, Python "
                      f"{platform.python_version()}, load {os.getloadavg()[0]:.2f} at the end", "",
                      *rows])
    print(text)
    if args.out:
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
