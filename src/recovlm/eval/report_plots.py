"""The report's pictures: each motion metric against the step, each Table I column's scores
with their 95% intervals beside the paper's, and the failure-type confusion matrices of the
task-level cells. Every function reads typed records (:class:`~recovlm.eval.tables.CellData`)
and writes PNGs under the report's assets folder."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from recovlm.eval.records import EpisodeRecord, TrialRecord
from recovlm.eval.tables import CellData

ASSETS = "report_assets"


def _series(ep: EpisodeRecord, name: str) -> list[float]:
    """``name`` at the start and after each step; a step without it keeps the last value."""
    out, last = [], math.nan
    for v in ep.series(name):
        last = float(v) if v is not None else last
        out.append(last)
    return out


def metric_plots(cells: list[CellData], assets: Path) -> list[dict[str, str]]:
    """One PNG per motion task: each metric against the step, one line per cell."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figures = []
    def episodes(c: CellData) -> list[EpisodeRecord]:
        return [r for r in c.records if isinstance(r, EpisodeRecord)]

    tasks = sorted({c.task for c in cells if any(ep.steps for ep in episodes(c))})
    for task in tasks:
        tcells = [c for c in cells if c.task == task and episodes(c)]
        names = sorted({n for c in tcells for ep in episodes(c) for n in ep.start_metrics})
        if not names:
            continue
        fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 3.2), squeeze=False)
        for ax, name in zip(axes[0], names):
            for c in tcells:
                series = [_series(ep, name) for ep in episodes(c)]
                n = max(len(s) for s in series)
                arr = np.full((len(series), n), np.nan)
                for i, s in enumerate(series):
                    arr[i, :len(s)] = s
                    arr[i, len(s):] = s[-1]  # an episode that stopped keeps its last value
                mean = np.nanmean(arr, axis=0)
                x = np.arange(n)
                ax.plot(x, mean, marker=".", label=c.label)
                if len(series) > 1:
                    ax.fill_between(x, np.nanmin(arr, 0), np.nanmax(arr, 0), alpha=0.15)
            ceiling = next((c.summary.get("ceiling", {}).get(name) for c in tcells
                            if name in c.summary.get("ceiling", {})), None)
            if ceiling is not None:
                ax.axhline(ceiling, ls="--", c="grey", lw=1, label="ceiling")
            ax.set_title(f"{task}: {name}", fontsize=9)
            ax.set_xlabel("step")
            ax.grid(alpha=0.3)
        axes[0][0].legend(fontsize=7)
        fig.tight_layout()
        path = assets / f"metrics_{task}.png"
        fig.savefig(path, dpi=80)
        plt.close(fig)
        figures.append({"task": task, "path": f"{ASSETS}/{path.name}"})
    return figures


def score_plots(cells: list[CellData], assets: Path) -> list[dict[str, str]]:
    """One PNG per column of Table I: each cell's final metric with its 95% CI (a dot and a
    bar per policy or model, strategy and wording), and the paper's numbers beside them
    (hollow diamonds), so a reader sees at a glance which differences the CIs allow."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from recovlm.eval.tables import paper_results

    spec = paper_results()["table_I"]
    figures = []
    for col, c in spec["columns"].items():
        rows = [(f"{x.label} [{x.wording}]", x.summary["metrics"][c["metric"]])
                for x in cells if x.task == c["task"] and c["metric"] in x.summary.get("metrics", {})
                and x.summary["metrics"][c["metric"]].get("n")]
        paper = []
        for r in spec["rows"]:
            v = r["values"].get(col)
            if v is not None:
                paper.append((f"paper: {r['label']}", v[0] / v[1] if isinstance(v, list) else v))
        if not rows:
            continue
        fig, ax = plt.subplots(figsize=(6.4, 0.32 * (len(rows) + len(paper)) + 1.0))
        labels = []
        for i, (label, m) in enumerate(rows):
            lo, hi = (v if v is not None and not math.isnan(v) else m["mean"]
                      for v in m.get("ci95") or [None, None])
            # (a CI rounded in the summary can sit a hair inside its mean)
            ax.errorbar(m["mean"], i, xerr=[[max(0.0, m["mean"] - lo)], [max(0.0, hi - m["mean"])]],
                        fmt="o", color="C0", capsize=3)
            labels.append(label)
        for j, (label, v) in enumerate(paper, start=len(rows)):
            ax.plot(v, j, marker="D", mfc="none", color="C3")
            labels.append(label)
        ax.set_yticks(range(len(labels)), labels, fontsize=7)
        ax.invert_yaxis()
        ax.set_xlabel(f"{c['label']} (mean, 95% CI)", fontsize=8)
        ax.set_title(c["task"], fontsize=9)
        ax.grid(axis="x", alpha=0.3)
        fig.tight_layout()
        path = assets / f"scores_{c['task']}.png"
        fig.savefig(path, dpi=80)
        plt.close(fig)
        figures.append({"task": c["task"], "path": f"{ASSETS}/{path.name}"})
    return figures


_TAIL = ("none", "other", "no_answer")


def _type_order(label: str) -> tuple:
    """Failure types in the paper's order (1-8), then none, other, no_answer, then the rest."""
    from recovlm.eval.tables import match_failure_type

    if label in _TAIL:
        return (100 + _TAIL.index(label), label)
    t = match_failure_type(label)
    return (t["id"] if t else 200, label)


def confusion_matrix(records: list[TrialRecord]) -> tuple[list[str], list[str], np.ndarray] | None:
    """(true types, predicted types, counts) of a task-level cell; None when nothing to show.

    The predicted axis always has ``none`` and ``other`` besides the true types, so a miss
    and a wrong name are visible; the diagonal is the closed-set count (analysis_closed).
    """
    pairs = [(r.true_type, r.predicted_type) for r in records]
    pairs = [(t, p) for t, p in pairs if t is not None and p is not None]
    if not pairs:
        return None
    truth = sorted({t for t, _ in pairs}, key=_type_order)
    pred = sorted({p for _, p in pairs} | set(truth) | {"none", "other"}, key=_type_order)
    m = np.zeros((len(truth), len(pred)), int)
    for t, p in pairs:
        m[truth.index(t), pred.index(p)] += 1
    return truth, pred, m


def confusion_plots(cells: list[CellData], assets: Path) -> list[dict[str, Any]]:
    """Failure type (true) against the type the model named, for task-level cells: a PNG and
    the same counts as a table (``header``, ``rows``, ``markdown``)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figures = []
    for c in cells:
        cm = confusion_matrix(c.trials)
        if cm is None:
            continue
        truth, pred, m = cm
        fig, ax = plt.subplots(figsize=(2.2 + 0.62 * len(pred), 1.6 + 0.42 * len(truth)))
        ax.imshow(m, cmap="Blues", vmin=0, vmax=max(1, int(m.max())), aspect="auto")
        ax.set_xticks(range(len(pred)), pred, rotation=40, ha="right", fontsize=7)
        ax.set_yticks(range(len(truth)), truth, fontsize=7)
        for i in range(len(truth)):
            for j in range(len(pred)):
                dark = m[i, j] > 0.6 * m.max()
                ax.text(j, i, str(m[i, j]), ha="center", va="center", fontsize=7,
                        color="white" if dark else "black")
        ax.set_xlabel("named by the recoverer", fontsize=8)
        ax.set_ylabel("true failure type", fontsize=8)
        ax.set_title(c.key, fontsize=8)
        fig.tight_layout()
        path = assets / f"confusion_{c.key}.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        header = ["true / named", *pred]
        rows = [[t, *(str(int(v)) for v in m[i])] for i, t in enumerate(truth)]
        md = "\n".join(["| " + " | ".join(header) + " |",
                        "|" + "---|" * len(header),
                        *("| " + " | ".join(r) + " |" for r in rows)])
        figures.append({"cell": c.key, "path": f"{ASSETS}/{path.name}", "header": header,
                        "rows": rows, "markdown": md, "trials": int(m.sum()),
                        "correct": int(sum(m[i, pred.index(t)] for i, t in enumerate(truth)))})
    return figures
