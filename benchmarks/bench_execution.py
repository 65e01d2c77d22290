"""Executed recovery: the reference recoverer's plans run by the simulated arm, on held-out seeds.

Usage: python benchmarks/bench_execution.py [--seed 5] [--seeds 5] [--out FILE]

For both task-level suites it runs the reference recoverer (colour segmentation of the images,
a shortest plan on its own estimate of the state) on trial seeds ``seed .. seed+seeds-1`` of
every structure set, and executes each plan from the trial's failure state
(:mod:`recovlm.tasklevel.execution`). It reports per failure type R (the physics rebuilt the
reference) and P (the verifier's prediction), then executes two wrong plans per failure trial
(the paper's failure reasons: a missing precondition skill, "Place" first; and an irrelevant
sweep) so the agreement between verifier and physics is also measured where the verifier says
no. Timings: median wall time per skill kind, per executed plan, and trials per second
(rendering the trials is timed apart). Markdown on stdout (paste into docs/benchmarks.md).
Seeds 0-4 were used to develop the skills; 5 and up are held out.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import recovlm  # noqa: F401  (GL backend before mujoco)
from recovlm.skills.failures import FailureType
from recovlm.tasklevel.execution import execute_plan
from recovlm.tasklevel.reference_recoverer import ReferencePolicy
from recovlm.tasklevel.kind import run_suite
from recovlm.tasklevel.trials import generate_suite

WRONG_PLANS = {"place first": ["Place"], "needless sweep": ["Sweep away"]}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--trials-root", type=Path, default=None)
    args = ap.parse_args()
    root = args.trials_root or Path(tempfile.mkdtemp(prefix="recovlm-exec-"))
    lines = [f"command: `python benchmarks/bench_execution.py --seed {args.seed} --seeds "
             f"{args.seeds}`; machine: {platform.processor() or platform.machine()}, "
             f"{os.cpu_count()} cores, Python {platform.python_version()}", ""]
    per_type: dict[str, list[dict]] = defaultdict(list)
    skill_times: dict[str, list[float]] = defaultdict(list)
    plan_times: list[float] = []
    disagreements: list[dict] = []
    agree = n_plans = 0
    for suite in ("lego-pick", "lego-place"):
        t0 = time.perf_counter()
        trials = generate_suite(suite, seeds=args.seeds, seed=args.seed, root=root)
        gen_s = time.perf_counter() - t0
        with tempfile.TemporaryDirectory() as out:
            t1 = time.perf_counter()
            run_suite(suite, ReferencePolicy(), seeds=args.seeds, seed=args.seed, out=out,
                      trials_root=root)
            run_s = time.perf_counter() - t1
            import json
            records = [json.loads(x) for x in Path(out, "episodes.jsonl").read_text().splitlines()]
        lines.append(f"{suite}: {len(trials)} trials rendered in {gen_s:.1f} s; graded and "
                     f"executed in {run_s:.1f} s ({len(records) / run_s:.2f} trials/s)")
        for r in records:
            per_type[r["failure_type"]].append(r)
            for e in r["grading"]["execution"]["executions"]:
                n_plans += 1
                agree += e["agree"]
                plan_times.append(e["wall_s"])
                for s in e["skills"]:
                    skill_times[s["call"].split(" ")[0]].append(s["wall_s"])
            disagreements += r["grading"]["execution"]["disagreements"]
        for t in trials:  # wrong plans: where the verifier says no, physics must too
            if t.failure is FailureType.NONE:
                continue
            for name, plan in WRONG_PLANS.items():
                res = execute_plan(t, plan)
                n_plans += 1
                agree += res.agree
                if not res.agree:
                    disagreements.append({"trial": t.id, "label": name, "plan": plan,
                                          "predicted": res.predicted,
                                          "recovered": res.recovered,
                                          "differences": res.differences})
    lines += ["", "| failure type | n | P (verifier) | R (executed) | agreement |",
              "|---|---|---|---|---|"]
    for f, rs in per_type.items():
        n = len(rs)
        p = int(sum(r["metrics"]["planning"] for r in rs)) if f != "none" else "-"
        rr = sum(r["metrics"]["recovered"] for r in rs)
        ag = sum(r["metrics"]["agreement"] for r in rs)
        lines.append(f"| {f} | {n} | {p}/{n} | {int(rr)}/{n} | {int(ag)}/{n} |"
                     if f != "none" else f"| none (success) | {n} | - | {int(rr)}/{n} | "
                     f"{int(ag)}/{n} |")
    lines += ["", f"verifier vs physics over {n_plans} executed plans (reference plans and "
              f"{len(WRONG_PLANS)} wrong plans per failure trial): {agree}/{n_plans} agree "
              f"({100 * agree / max(1, n_plans):.1f}%)", "",
              "| skill | executions | median wall (s) | max (s) |", "|---|---|---|---|"]
    for k, v in sorted(skill_times.items()):
        lines.append(f"| {k} | {len(v)} | {statistics.median(v):.2f} | {max(v):.2f} |")
    if plan_times:
        lines.append(f"\nexecuted plan (layout + skills + grading): median "
                     f"{statistics.median(plan_times):.2f} s, max {max(plan_times):.2f} s")
    lines.append(f"\ndisagreements: {len(disagreements)}")
    for d in disagreements:
        lines.append(f"- {d['trial']} [{d['label']}] plan={d['plan']} predicted="
                     f"{d['predicted']} recovered={d['recovered']}: "
                     f"{'; '.join(d.get('differences') or [])}")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
