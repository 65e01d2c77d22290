"""The tables and summaries the commands print (rich): a run's summary, a dry run's queries
and cost estimate, the structure of a step's queries.
"""

from __future__ import annotations

from typing import Optional

from rich.console import Console
from rich.table import Table

from recovlm.cli.common import console


def print_summary(summary: dict) -> None:
    table = Table(title=f"{summary['task']} | policy={summary['policy']} strategy={summary.get('strategy')} "
                        f"| variation={summary.get('variation', 'clean')} | {summary['episodes']} episodes")
    for col in ("metric", "mean", "95% CI", "best step mean", "ceiling"):
        table.add_column(col)
    for name, m in summary["metrics"].items():
        best = summary.get("best_step_metrics", {}).get(name, {})
        ceiling = summary.get("ceiling", {}).get(name)
        table.add_row(name, f"{m['mean']:.4g}", f"[{m['ci95'][0]:.4g}, {m['ci95'][1]:.4g}]",
                      f"{best.get('mean', float('nan')):.4g}", "" if ceiling is None else f"{ceiling:.4g}")
    console.print(table)
    warnings = []
    if summary.get("parse_failures"):
        warnings.append(f"{summary['parse_failures']} model answers stayed invalid after a retry "
                        "(each was taken as no move along its axis, as the paper's code "
                        "does; a strategy with stop_ends_episode ends its episode instead)")
    if summary.get("policy_errors"):
        warnings.append(f"{summary['policy_errors']} episodes ended early on a policy error "
                        "(see 'events' in episodes.jsonl)")
    for line in warnings:
        console.print(f"[bold yellow]warning:[/] {line}")


def print_dry_run(plan) -> None:
    """What the sweep would send (structure of a step, calls, tokens, cost); sends nothing."""
    from recovlm.eval.estimate import estimate_plan

    rows = estimate_plan(plan)
    print_structure(plan, console)
    print_estimate(rows, console)
    console.print("images: attached per request (motion: counted from the first step's real "
                  "queries; task level: the reference and observation images, resent with "
                  "the history of every later turn, which the input tokens include)")
    console.print(f"{len(plan.runnable)} runnable cells, {len(plan.skipped)} skipped; "
                  "nothing was sent (dry run)")


def short_count(n: int) -> str:
    """``950``, ``9950``, ``12.8k``, ``891k``, ``1.67M``: a count in five characters."""
    if n < 10_000:
        return str(n)
    if n < 1_000_000:
        return f"{n / 1000:.3g}k"
    return f"{n / 1e6:.3g}M"


def compact_table(title: Optional[str], **kw) -> Table:
    """A rich table without vertical rules or outer padding, so that its names and counts
    fit 80 columns."""
    from rich import box

    return Table(title=title, box=box.SIMPLE_HEAD, padding=(0, 1), collapse_padding=True,
                 pad_edge=False, title_justify="left", **kw)


def usd_text(cost: Optional[float]) -> str:
    return "?" if cost is None else f"{cost:.2f}"


def print_estimate(rows: list, console: Console) -> None:
    """The dry run's cost table, one per model, a row per cell named by its task and
    strategy (never cut) and counts in five characters: readable at 80 columns."""
    from recovlm.eval.runner import strategy_wording
    from recovlm.prompting.strategy import unworded

    console.print("[bold]dry run: the calls, images, tokens and cost of the model cells[/] "
                  "(upper bound: every step, and every replanning round, used)")
    by_model: dict[str, list] = {}
    for r in rows:  # one table per model and wording, so a row's strategy fits 80 columns
        paper = strategy_wording(r.strategy, None) == "paper"
        by_model.setdefault(f"model {r.model or '-'}" + (", the paper's words" if paper else ""),
                            []).append(r)
    for title, group in by_model.items():
        table = compact_table(title)
        table.add_column("task", no_wrap=True)
        table.add_column("strategy", overflow="fold", min_width=8)
        for col in ("eps", "steps", "calls", "judge", "imgs", "in", "out", "USD"):
            table.add_column(col, justify="right", no_wrap=True)
        for r in group:
            task = r.task or r.cell
            if r.seed is not None:
                task += f" s{r.seed}"
            table.add_row(task, unworded(r.strategy or "-"),
                          str(r.episodes) + (f"x{r.repeats}" if r.repeats > 1 else ""),
                          str(r.steps), short_count(r.queries),
                          short_count(r.judge_queries) if r.judge_queries else "-",
                          short_count(r.images), short_count(r.input_tokens),
                          short_count(r.output_tokens), usd_text(r.cost_usd))
        console.print(table)
    unknown = any(r.cost_usd is None and r.model != "openvla" for r in rows)
    cost = sum(r.cost_usd or 0.0 for r in rows)
    console.print(
        f"total: {sum(r.queries for r in rows):,} calls ({sum(r.judge_queries for r in rows):,} "
        f"of them judge calls), {sum(r.images for r in rows):,} images, "
        f"{sum(r.input_tokens for r in rows):,} input and {sum(r.output_tokens for r in rows):,} "
        f"output tokens, {cost:.2f} USD" + (" + unknown (USD ?: no price for the model)"
                                            if unknown else ""))
    console.print("eps: episodes, or task-level trials x repeats (x3: each trial sampled 3 "
                  "times); steps: steps per episode, or turns per trial (its closed-set branch "
                  "and judge call included); calls: requests to the model, judge calls "
                  "included; in, out: input and output tokens; k, M: thousands, millions.")


def step_structure(shapes) -> list[str]:
    """One line per request of a step, numbered: ``1 detector:up/down, 1 image`` and
    ``2 correction:up/down, continues 1`` (the same conversation, no new image)."""
    number = {x.name: i for i, x in enumerate(shapes, 1)}
    lines = []
    for i, x in enumerate(shapes, 1):
        if x.continues:
            how = f"continues {number.get(x.continues, x.continues)}"
        else:
            how = f"{x.images} image{'s' if x.images != 1 else ''}"
            if x.uses_analysis:
                how += ", quotes the detector"
        lines.append(f"{i} {x.name}, {how}")
    return lines


def print_structure(plan, console: Console) -> None:
    """Per motion (task, strategy) with a model: the requests of one step, in order, which
    carry images and which continue an earlier turn (the paper's per-axis summary turns)."""
    from recovlm.eval.estimate import first_step_queries
    from recovlm.prompting.strategy import strategy_label

    table = compact_table("query structure of one step (motion cells with a model)")
    table.add_column("task", no_wrap=True)
    table.add_column("strategy", no_wrap=True)
    table.add_column("n", justify="right")
    table.add_column("requests of one step, in order", overflow="fold")
    seen: set[tuple[str, Optional[str]]] = set()
    for c in plan.runnable:
        if c.policy != "vlm" or c.kind != "motion" or (c.task, c.strategy) in seen:
            continue
        seen.add((c.task, c.strategy))
        shapes = first_step_queries(c.task, c.strategy)
        if not shapes:
            continue
        table.add_row(c.task, strategy_label(c.strategy), str(len(shapes)),
                      "\n".join(step_structure(shapes)))
    if seen:
        console.print(table)
