"""``recovlm compare RUN... --out DIR``: a leaderboard of models and strategies across runs.

Every cell of every run folder given (a sweep's folder, or one ``recovlm run`` folder) falls
into a row: the policy or model (with its server when it is not the official API), the
strategy, the wording and the scene variation. Each row shows, per task, the task's headline
metric (the motion task's own, the suites' D, A and P) over all of the row's episodes with its
95% interval, and what it cost: model calls, tokens and dollars per episode, and dollars per
success where the metric is a success rate.

Paired differences: each row against the first one (the first run's first row), task by task,
on the episodes both ran with the same seed (a trial: the same trial id and repeat), with a
percentile-bootstrap interval of the mean difference. Seeds give the same episodes anywhere,
so a pair is the same start, the same scene; the pairing removes the scene's share of the
spread. The paper's own numbers (its Table I) are rows of their own, where the task is one
of the paper's.

Written: ``leaderboard.md``, ``leaderboard.html`` and ``leaderboard.csv`` (long form: one line
per row, task and metric).
"""

from __future__ import annotations

import csv
import html
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from recovlm.eval.records import Record
from recovlm.eval.stats import bootstrap_ci, summarize_metric
from recovlm.eval.tables import CellData, fmt_metric, load_cells, paper_results

SUITE_METRICS = ("detection", "analysis", "planning")


def task_metrics(task: str) -> tuple[str, ...]:
    """The headline metric(s) of a task: the suites' D, A, P; a motion task's own."""
    if task in ("lego-pick", "lego-place"):
        return SUITE_METRICS
    try:
        from recovlm.tasks.registry import get_task_class

        return (get_task_class(task).protocol.metric,)
    except Exception:  # a task this checkout lacks (or lego-build): whatever it measured
        return ()


@dataclass
class Row:
    """One leaderboard row: the cells of one (policy or model, strategy, wording, variation)."""

    label: str
    strategy: str
    wording: str
    variation: str
    cells: list[CellData] = field(default_factory=list)

    def records(self, task: str | None = None) -> list[Record]:
        return [r for c in self.cells if task is None or c.task == task for r in c.records]

    @property
    def tasks(self) -> list[str]:
        return sorted({c.task for c in self.cells})


def group_rows(cells: list[CellData]) -> list[Row]:
    """Cells into rows, in the order their first cell came. A row is a model (a policy that
    asks none: the policy); a policy other than the paper's VLM controller that asks a model
    (PIVOT) is named with it, and a watched policy with its monitor."""
    rows: dict[tuple, Row] = {}
    for c in cells:
        label = c.model or c.policy
        if c.model and c.policy != "vlm":
            label = f"{c.policy} {c.model}"
        if c.monitor:
            label = f"{label} watched by {c.monitor}"
        key = (label, c.base_strategy or "-", c.wording, c.variation)
        rows.setdefault(key, Row(*key)).cells.append(c)
    return list(rows.values())


def metric_values(eps: list[Record], metric: str) -> dict[Any, float]:
    """Each episode's value of ``metric``, by the key episodes are paired on
    (:attr:`~recovlm.eval.records.Record.pair_key`: a seed; a trial and repeat)."""
    out = {}
    for ep in eps:
        v = ep.metrics.get(metric)
        if isinstance(v, (int, float)) and not math.isnan(float(v)):
            out.setdefault(ep.pair_key, float(v))
    return out


def usage(eps: list[Record]) -> dict[str, float | None]:
    """Model calls, tokens and USD per episode (None where no price is known)."""
    if not eps:
        return {"calls": None, "tokens": None, "usd": None}
    calls = tokens = 0
    usd: float | None = 0.0
    for ep in eps:
        for call in ep.calls():
            calls, tokens = calls + 1, tokens + call.input_tokens + call.output_tokens
            usd = None if usd is None or call.cost_usd is None else usd + call.cost_usd
    n = len(eps)
    return {"calls": calls / n, "tokens": tokens / n, "usd": None if usd is None else usd / n}


def paired_difference(base: dict[Any, float], other: dict[Any, float]) -> dict[str, Any] | None:
    """Mean of ``other - base`` on the keys both have, with a bootstrap 95% interval."""
    shared = sorted(set(base) & set(other), key=str)
    if not shared:
        return None
    diffs = [other[k] - base[k] for k in shared]
    lo, hi = bootstrap_ci(diffs)
    return {"mean": sum(diffs) / len(diffs), "ci95": [lo, hi], "n": len(diffs)}


@dataclass
class Leaderboard:
    rows: list[Row]
    columns: list[tuple[str, str]]  # (task, metric)
    entries: list[dict[str, Any]]  # long form: row, task, metric, mean, ci, n, costs
    paired: list[dict[str, Any]]  # row vs the first row, per task and metric
    paper: list[dict[str, Any]]  # the paper's numbers, where a column is one of its


def row_name(r: Row) -> str:
    """The row in one cell of a table: ``literal: / full / paper / clean``."""
    return " / ".join((r.label, r.strategy, r.wording, r.variation))


def build(runs: list[Path]) -> Leaderboard:
    """The leaderboard of the cells in ``runs`` (each a sweep's folder or a run folder)."""
    cells = [c for run in runs for c in load_cells(Path(run))]
    if not cells:
        raise ValueError(f"no run cells (summary.json) in {', '.join(map(str, runs))}")
    rows = group_rows(cells)
    columns = [(t, m) for t in sorted({c.task for c in cells}) for m in task_metrics(t)]
    entries, paired = [], []
    base = rows[0]
    for r in rows:
        for task, metric in columns:
            vals = metric_values(r.records(task), metric)
            if not vals:
                continue
            stat = summarize_metric(metric, list(vals.values()))
            entries.append({"row": row_name(r), "task": task, "metric": metric, **stat,
                            "text": fmt_metric(metric, stat),
                            **costs(r.records(task), columns if metric == "success" else [])})
            if r is not base:
                d = paired_difference(metric_values(base.records(task), metric), vals)
                if d:
                    paired.append({"row": row_name(r), "baseline": row_name(base), "task": task,
                                   "metric": metric, **d})
    return Leaderboard(rows, columns, entries, paired, paper_rows(columns))


def costs(eps: list[Record], columns: list[tuple[str, str]]) -> dict[str, Any]:
    """Calls, tokens and USD per episode of ``eps``, and USD per success over the success
    metrics among ``columns`` (None: no price known, or nothing succeeded)."""
    cost = usage(eps)
    wins = sum(v for t, m in columns if m == "success"
               for v in metric_values([e for e in eps if e.task == t], m).values())
    return {"calls_per_episode": cost["calls"], "tokens_per_episode": cost["tokens"],
            "usd_per_episode": cost["usd"],
            "usd_per_success": None if cost["usd"] is None or not wins
            else cost["usd"] * len(eps) / wins}


def paper_rows(columns: list[tuple[str, str]]) -> list[dict[str, Any]]:
    """The paper's Table I rows, on the columns that are its tasks and metrics."""
    spec = paper_results()["table_I"]
    by_column = {(c["task"], c["metric"]): name for name, c in spec["columns"].items()}
    out = []
    for row in spec["rows"]:
        for task, metric in columns:
            name = by_column.get((task, metric))
            if name is None or name not in row["values"]:
                continue
            v = row["values"][name]
            mean, text = ((v[0] / v[1], f"{v[0]}/{v[1]}") if isinstance(v, list)
                          else (float(v), fmt_metric(metric, {"mean": float(v)})))
            out.append({"row": f"paper: {row['label']}", "task": task, "metric": metric,
                        "mean": mean, "text": text,
                        "wording": "paper" if row["match"].get("policy") == "vlm" else "-"})
    return out


def _cost(v: float | None, digits: int = 3) -> str:
    return "-" if v is None else f"{v:.{digits}g}"


def table(board: Leaderboard) -> tuple[list[str], list[list[str]]]:
    """The leaderboard as a header and rows of text (the paper's rows last)."""
    header = ["model / policy", "strategy", "wording", "variation",
              *[f"{t} {m}" for t, m in board.columns],
              "calls / episode", "tokens / episode", "USD / episode", "USD / success"]
    found = {(e["row"], e["task"], e["metric"]): e for e in board.entries}
    body = []
    for r in board.rows:
        name = row_name(r)
        first = costs(r.records(), board.columns)  # over all of the row's tasks
        body.append([r.label, r.strategy, r.wording, r.variation,
                     *[found[name, t, m]["text"] if (name, t, m) in found else "-"
                       for t, m in board.columns],
                     _cost(first.get("calls_per_episode")), _cost(first.get("tokens_per_episode"), 4),
                     _cost(first.get("usd_per_episode")), _cost(first.get("usd_per_success"))])
    papers: dict[str, dict] = {e["row"]: {} for e in board.paper}
    wording = {e["row"]: e["wording"] for e in board.paper}
    for e in board.paper:
        papers[e["row"]][e["task"], e["metric"]] = e["text"]
    for label, vals in papers.items():
        body.append([label, "full" if wording[label] == "paper" else "-", wording[label],
                     "real robot", *[vals.get((t, m), "-") for t, m in board.columns],
                     "-", "-", "-", "-"])
    return header, body


def _fmt_diff(d: dict[str, Any]) -> str:
    lo, hi = d["ci95"]
    return f"{d['mean']:+.3g} [{lo:+.3g}, {hi:+.3g}]"


def markdown(board: Leaderboard) -> str:
    header, body = table(board)
    lines = ["### Leaderboard", "", "| " + " | ".join(header) + " |",
             "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in body]
    lines += ["", "- Each metric over all of the row's episodes, with its 95% interval (Wilson "
              "for rates, bootstrap otherwise); costs per episode over all its tasks.",
              "- USD / success: the row's dollars over its successes (tasks whose metric is a "
              "success rate); '-' where no price is known or nothing succeeded. The CSV has "
              "each task's own costs.",
              "- Paper rows: its Table I (GPT-4o and OpenVLA on a real robot, 10 starts each)."]
    if board.paired:
        lines += ["", f"### Paired differences against {row_name(board.rows[0])}", "",
                  "| row | task | metric | difference [95% CI] | shared episodes |",
                  "|---|---|---|---|---|"]
        lines += [f"| {p['row']} | {p['task']} | {p['metric']} | {_fmt_diff(p)} | {p['n']} |"
                  for p in board.paired]
        lines += ["", "- Row minus the first row, on the episodes both ran with the same seed "
                  "(the same start and scene); percentile-bootstrap interval of the mean."]
    return "\n".join(lines) + "\n"


def html_page(board: Leaderboard, md: str) -> str:
    """A page that shows the tables (no script, no external resource)."""
    def tab(header: list[str], body: list[list[str]]) -> str:
        head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
        rows = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>"
                       for r in body)
        return f"<table><tr>{head}</tr>{rows}</table>"

    header, body = table(board)
    parts = ["<h2>Leaderboard</h2>", tab(header, body)]
    if board.paired:
        parts += [f"<h2>Paired differences against {html.escape(row_name(board.rows[0]))}</h2>",
                  tab(["row", "task", "metric", "difference [95% CI]", "shared episodes"],
                      [[p["row"], p["task"], p["metric"], _fmt_diff(p), str(p["n"])]
                       for p in board.paired])]
    notes = "".join(f"<li>{html.escape(line[2:])}</li>" for line in md.splitlines()
                    if line.startswith("- "))
    style = ("body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}"
             "td,th{border:1px solid #ccc;padding:4px 8px;text-align:left}th{background:#eee}")
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>recovlm leaderboard"
            f"</title><style>{style}</style></head><body>{''.join(parts)}<ul>{notes}</ul>"
            "</body></html>\n")


def write(board: Leaderboard, out: Path) -> list[Path]:
    """``leaderboard.md``, ``.html`` and ``.csv`` (long form) under ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    md = markdown(board)
    (out / "leaderboard.md").write_text(md, encoding="utf-8")
    (out / "leaderboard.html").write_text(html_page(board, md), encoding="utf-8")
    fields = ["source", "row", "task", "metric", "mean", "ci_low", "ci_high", "n",
              "calls_per_episode", "tokens_per_episode", "usd_per_episode", "usd_per_success",
              "baseline"]
    with open(out / "leaderboard.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=fields, extrasaction="ignore")
        w.writeheader()
        for source, items in (("ours", board.entries), ("paired", board.paired),
                              ("paper", board.paper)):
            for e in items:
                lo, hi = (e.get("ci95") or [None, None])[:2]
                w.writerow({**e, "source": source, "ci_low": lo, "ci_high": hi})
    return [out / f"leaderboard.{x}" for x in ("md", "html", "csv")]
