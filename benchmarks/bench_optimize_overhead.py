"""What ``recovlm optimize`` adds to each trial beyond the episodes it runs.

Runs the Optuna search (the shipped space, TPE, the median pruner, SQLite storage) against
the fixture answerer (``literal-limited:``) on one train seed, times every episode inside the
trials, and reports per trial: the trial's wall time (Optuna's start to complete), the
episodes' time, and the rest (the sampler's suggestions, the strategy and policy built from
them, reporting and pruning, the seed ledger), plus the gap between trials (asking the
storage for the next trial). A FIXTURE model, so the episode time is simulation and the
fixture's pixel reading; the overhead is what a real model's trial would add too.

    .venv/bin/python benchmarks/bench_optimize_overhead.py [--trials 12]   (Markdown)
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=12)
    ap.add_argument("--seed", type=int, default=101)
    args = ap.parse_args()

    from recovlm.optimize.evaluate import BudgetMeter, Evaluator
    from recovlm.optimize.search import run_search
    from recovlm.optimize.space import load_space
    from recovlm.vlm.cache import ResponseCache

    episode_s: list[float] = []
    original = Evaluator.episode

    def timed(self, *a, **k):
        t0 = time.perf_counter()
        try:
            return original(self, *a, **k)
        finally:
            episode_s.append(time.perf_counter() - t0)

    Evaluator.episode = timed  # type: ignore[method-assign]
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        meter = BudgetMeter()
        train = Evaluator("train", {"target-reach": 1.0}, [args.seed], "literal-limited:", out,
                          meter, cache=ResponseCache(out / "cache.sqlite"))
        t0 = time.perf_counter()
        study = run_search(load_space(), train, meter, out, trials=args.trials, resume=False,
                           prune_after=1, log=lambda m: None)
        total = time.perf_counter() - t0
        train.close()
    trials = [t for t in study.trials if t.datetime_complete is not None]
    walls = [(t.datetime_complete - t.datetime_start).total_seconds() for t in trials]
    over = [w - e for w, e in zip(walls, episode_s)]
    gaps = [(b.datetime_start - a.datetime_complete).total_seconds()
            for a, b in zip(trials, trials[1:])]
    med = statistics.median
    print(f"Command: `python benchmarks/bench_optimize_overhead.py --trials {args.trials}`  ")
    print(f"Machine: {platform.machine()}, {os.cpu_count()} cores (shared), Python "
          f"{platform.python_version()}, MUJOCO_GL={os.environ.get('MUJOCO_GL', 'default')}; "
          f"{len(trials)} trials of one target-reach episode each (seed {args.seed}), "
          f"{total:.1f} s in all; medians.\n")
    print("| per trial | median s | max s |\n|---|---|---|")
    for name, xs in (("trial wall time", walls), ("its episode", episode_s[:len(walls)]),
                     ("optimizer overhead (trial - episode)", over),
                     ("gap before the next trial (ask)", gaps)):
        print(f"| {name} | {med(xs):.4f} | {max(xs):.4f} |")
    print(f"\noverhead / trial wall time: {med(over) / med(walls):.1%}")


if __name__ == "__main__":
    main()
