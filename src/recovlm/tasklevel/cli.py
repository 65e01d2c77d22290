"""What ``recovlm run lego-pick|lego-place`` and ``recovlm tasks`` call (kept out of cli.py).

For the task-level suites ``--episodes`` is the number of seeds per (structure set, failure
type), at most the paper's 5; every suite also runs its success trials.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from rich.console import Console
from rich.table import Table

from .trials import SUITE_TITLES, SUITES

TASKLEVEL_TASKS = tuple(SUITES)
MAX_SEEDS = 5


def suite_rows() -> list[list[str]]:
    """Rows for the ``recovlm tasks`` table (task, actions, steps, step, metric)."""
    skills = "6 skills (plan)"
    return [[t, skills, "plan", "task level", "detection, analysis, planning"] for t in SUITES]


def make_recoverer(policy: str, strategy: str | None = None, vlm: str | None = None,
                   base_url: str | None = None, cache: Path | None = None,
                   cache_mode: str = "use", replan_rounds: int = 2):
    if policy == "reference":
        from .reference_recoverer import ReferencePolicy
        return ReferencePolicy()
    if policy == "vlm":
        if not vlm:
            raise ValueError("--policy vlm needs --vlm BACKEND:MODEL, e.g. openai:gpt-4o")
        from recovlm.vlm.factory import make_client

        from .vlm_recoverer import VLMRecoverer
        store = None
        if cache is not None:
            from recovlm.vlm.cache import ResponseCache
            store = ResponseCache(cache, cache_mode)
        client = make_client(vlm, base_url=base_url, cache=store)
        return VLMRecoverer(client, strategy=strategy or "decomposed", replan_rounds=replan_rounds)
    raise ValueError(f"policy {policy!r} does not apply to the task-level suites; "
                     "use reference or vlm")


def run_tasklevel(task: str, *, policy: str, strategy: str | None, vlm: str | None,
                  base_url: str | None, cache: Path | None, cache_mode: str, episodes: int,
                  out: Path, resume: bool, console: Console,
                  fail: Callable[[str], None]) -> dict | None:
    from recovlm.vlm.base import VLMError

    from .suite import format_table, run_suite

    try:
        rec = make_recoverer(policy, strategy, vlm, base_url, cache, cache_mode)
    except (ValueError, VLMError) as err:
        fail(str(err))
        return None
    seeds = max(1, min(episodes, MAX_SEEDS))
    console.print(f"{task}: {SUITE_TITLES[task]}; {seeds} seed(s) x 3 structure sets per type")
    try:
        summary = run_suite(task, rec, seeds=seeds, out=out, resume=resume,
                            on_trial=lambda r: None)
    except FileExistsError as err:
        fail(str(err))
        return None
    print_tasklevel(summary, console)
    console.print(f"results in {out}/ (episodes.jsonl, summary.json)")
    return summary


def print_tasklevel(summary: dict, console: Console) -> None:
    from .suite import format_table

    t = Table(title=f"{summary['task']} | policy={summary['policy']} "
                    f"strategy={summary.get('strategy')} model={summary.get('model')} | "
                    f"{summary['episodes']} trials")
    for col in ("failure", "n", "D", "A", "P", "P (verified replanning)", "paper GPT-4o D/A/P of 15"):
        t.add_column(col)
    for row in format_table(summary):
        t.add_row(*row)
    console.print(t)
    m = summary["metrics"]
    console.print(" ".join(f"{k}={v['mean']:.3f} [{v['ci95'][0]:.2f}, {v['ci95'][1]:.2f}]"
                           for k, v in m.items() if v["n"]))
