"""First run of a sweep config with nothing cached: wall clock, CPU and how busy the cores were.

Usage: python benchmarks/bench_first_run.py [--config configs/paper.yaml] [--policies reference]
           [--workers 2] [--tasks lego-pick,lego-place] [--src DIR ...] [--repeats 1]

Each run is ``recovlm bench CONFIG --policies P --workers N`` in a child process with a fresh,
empty trial cache (``RECOVLM_TRIALS_DIR``: the trials and their plans' executions are
rendered and executed anew) into a fresh output folder. ``--src`` names source trees to
compare (``PYTHONPATH``; default: the installed package); with several, the runs alternate
(A B A B ...) so a change in the machine's load hits both alike. Reported per run: wall
clock, the children's user + system CPU, CPU / wall (2.0 is both of 2 cores busy all the
time) and the load average before and after, since on a shared machine wall clock alone
says little. Markdown on stdout.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time


def one_run(src: str | None, args: argparse.Namespace) -> dict:
    """One cold sweep in a child process; its wall clock, CPU and the load around it."""
    trials = tempfile.mkdtemp(prefix="recovlm-first-trials-")
    out = tempfile.mkdtemp(prefix="recovlm-first-out-")
    env = {**os.environ, "RECOVLM_TRIALS_DIR": trials}
    if src:
        env["PYTHONPATH"] = src
    cmd = [sys.executable, "-m", "recovlm", "bench", args.config, "--policies", args.policies,
           "--workers", str(args.workers), "--out", out]
    if args.tasks:
        cmd += ["--tasks", args.tasks]
    before = os.getloadavg()[0]
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}")
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    last = [ln for ln in proc.stdout.splitlines() if "trials run in" in ln]
    return {"src": src or "installed", "wall_s": wall, "cpu_s": cpu, "busy": cpu / wall,
            "load_before": before, "load_after": os.getloadavg()[0],
            "summary": last[-1].strip() if last else ""}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default="configs/paper.yaml")
    ap.add_argument("--policies", default="reference")
    ap.add_argument("--tasks", default=None)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--src", action="append", default=None)
    ap.add_argument("--repeats", type=int, default=1)
    args = ap.parse_args()
    srcs = args.src or [None]
    print(f"command: `python benchmarks/bench_first_run.py --config {args.config} --policies "
          f"{args.policies} --workers {args.workers}" + (f" --tasks {args.tasks}" if args.tasks
                                                          else "")
          + "".join(f" --src {s}" for s in args.src or []) + f" --repeats {args.repeats}`; "
          f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}\n")
    rows = [one_run(src, args) for _ in range(args.repeats) for src in srcs]
    print("| source | wall (s) | CPU user+sys (s) | CPU / wall | load before / after |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['src']} | {r['wall_s']:.1f} | {r['cpu_s']:.1f} | {r['busy']:.2f} | "
              f"{r['load_before']:.1f} / {r['load_after']:.1f} |")
    if len(srcs) > 1:
        med = {s or "installed": statistics.median(r["wall_s"] for r in rows
                                                   if r["src"] == (s or "installed"))
               for s in srcs}
        base = med[srcs[0] or "installed"]
        print("\nmedian wall: " + ", ".join(f"{k} {v:.1f} s ({v / base:.2f}x)"
                                            for k, v in med.items()))
    for r in rows:
        print(f"\n{r['src']}: {r['summary']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
