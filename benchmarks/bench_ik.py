"""The cost of CPU-independent arithmetic (issue 24): the arm's IK solve, one Cartesian move
(IK, ramp and physics settle), and whole reference episodes without frames, for the code of
two checkouts, run back to back in alternating processes.

    .venv/bin/python benchmarks/bench_ik.py --before /path/to/old/checkout [--rounds 5]

Each round runs both checkouts once (``PYTHONPATH=<checkout>/src``); the figures are medians
over rounds of per-round medians, and the ratio is after / before.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]

PROBE = r"""
import json, statistics, time
import recovlm  # noqa: F401  (GL backend)
import numpy as np
from recovlm.eval.runner import run_episode
from recovlm.policies.reference import ReferencePolicy
from recovlm.tasks import make_task

out = {}
task = make_task("target-reach")
task.reset(0)
w = task.world
q0 = w.data.qpos.copy()
target = w.ee_pos() + np.array([0.04, 0.0, 0.0])
samples = []
for _ in range(200):
    t = time.perf_counter(); w.ik.solve(q0, target, w.target_mat); samples.append(time.perf_counter() - t)
out["ik_solve_us"] = 1e6 * statistics.median(samples)
samples = []
for i in range(20):
    t = time.perf_counter(); w.move_ee([0.02 if i % 2 else -0.02, 0.0, 0.0]); samples.append(time.perf_counter() - t)
out["move_ms"] = 1e3 * statistics.median(samples)
task.close()
for tid in ("target-reach", "grasp-1d"):
    task = make_task(tid)
    run_episode(task, ReferencePolicy(task), 0, None)  # warm
    samples = []
    for seed in range(3):
        t = time.process_time(); run_episode(task, ReferencePolicy(task), seed, None)
        samples.append(time.process_time() - t)
    out[f"episode_cpu_s[{tid}]"] = statistics.median(samples)
    task.close()
print(json.dumps(out))
"""


def run(checkout: Path) -> dict[str, float]:
    env = {**os.environ, "PYTHONPATH": str(checkout / "src")}
    proc = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True,
                          check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--before", type=Path, required=True, help="the old checkout")
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    rounds = {"before": [], "after": []}
    for _ in range(args.rounds):
        rounds["before"].append(run(args.before))
        rounds["after"].append(run(HERE))
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; "
          f"OPENBLAS_CORETYPE={os.environ.get('OPENBLAS_CORETYPE', '(unset)')}; "
          f"{args.rounds} rounds")
    print(f"{'measure':32} {'before':>10} {'after':>10} {'ratio':>7}")
    for key in rounds["after"][0]:
        b = statistics.median(r[key] for r in rounds["before"])
        a = statistics.median(r[key] for r in rounds["after"])
        print(f"{key:32} {b:10.3f} {a:10.3f} {a / b:7.2f}")


if __name__ == "__main__":
    main()
