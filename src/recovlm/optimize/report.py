"""The optimizer's report: ``report.html`` with four figures (matplotlib PNGs beside it).

- ``curve.png``: the best train score so far against the calls sent and the dollars spent;
- ``pareto.png``: every finished trial's score against its cost per episode, the Pareto
  front joined;
- ``importance.png``: the knobs' importance (Optuna's PED-ANOVA evaluator, which needs no
  scikit-learn, unlike fANOVA);
- ``prompt.png``: the winning strategy's first query rendered on a real frame (the
  first train seed's scene), next to the paper's ``full``, with their texts.

The held-out table gives each strategy's score and task metric on the test seeds with 95%
CIs, clean and under scene variation. Where the run has the instance-adaptive choice
(``result.json``'s ``adaptive``: ``--adaptive K`` or ``recovlm optimize-adaptive``), a section
gives its candidates, the rule's labels and picks, adaptive against the single best and the
oracle with 95% CIs, and whether it beats the single best. A fixture run says so in its title
and on every figure.
"""

from __future__ import annotations

import logging
import html
import json
from pathlib import Path
from typing import Any

import numpy as np

from recovlm.eval.stats import summarize_metric

_log = logging.getLogger(__name__)


def summarize_test(results: list[Any], tasks: dict[str, float]) -> dict[str, Any]:
    """Score and task metrics (mean, 95% CI) of one strategy's test episodes."""
    from recovlm.optimize.search import weighted_score

    names = sorted({k for r in results for k in r.metrics})
    return {"score": summarize_metric("score", [r.score for r in results]),
            "weighted_score": weighted_score(results, tasks),
            "metrics": {n: summarize_metric(n, [r.metrics.get(n) for r in results]) for n in names},
            "cost_per_episode": float(np.mean([r.cost_usd for r in results])) if results else 0.0,
            "episodes": len(results), "seeds": sorted({r.seed for r in results})}


def _label(result: dict[str, Any]) -> str:
    return " [FIXTURE: a stand-in model, not a result]" if result.get("fixture") else ""


def plot_curve(trials: list[dict[str, Any]], path: Path, label: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    done = sorted((t for t in trials if t["state"] == "COMPLETE"), key=lambda t: t["number"])
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    best, xs_calls, xs_usd, ys = -1.0, [], [], []
    for t in done:
        best = max(best, t["value"])
        xs_calls.append(t.get("run_calls", 0))
        xs_usd.append(t.get("run_usd", 0.0))
        ys.append(best)
    for ax, xs, name in ((axes[0], xs_calls, "model calls sent"), (axes[1], xs_usd, "USD spent")):
        ax.step(xs, ys, where="post", color="tab:blue")
        ax.plot(xs, ys, "o", ms=3, color="tab:blue")
        ax.set_xlabel(name)
        ax.set_ylabel("best train score so far")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    fig.suptitle("search curve" + label, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_pareto(trials: list[dict[str, Any]], path: Path, label: str) -> list[int]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from recovlm.optimize.search import pareto_front

    done = [t for t in trials if t["state"] == "COMPLETE"]
    pts = [(t["value"], t.get("cost_per_episode", 0.0)) for t in done]
    front = pareto_front(pts)
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    ax.scatter([p[1] for p in pts], [p[0] for p in pts], s=14, color="0.6", label="trials")
    fx, fy = [pts[i][1] for i in front], [pts[i][0] for i in front]
    ax.plot(fx, fy, "o-", color="tab:red", ms=5, label="Pareto front")
    for i in front:
        ax.annotate(f"#{done[i]['number']}", (pts[i][1], pts[i][0]), fontsize=7,
                    xytext=(3, 3), textcoords="offset points")
    ax.set_xlabel("cost per episode (USD)")
    ax.set_ylabel("train score")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("score against cost" + label, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [done[i]["number"] for i in front]


def importances(out: Path) -> dict[str, float]:
    """Optuna's PED-ANOVA importance of each knob over the finished trials ({} when too few)."""
    import optuna
    from optuna.importance import PedAnovaImportanceEvaluator

    from recovlm.optimize.search import STUDY_NAME

    study = optuna.load_study(study_name=STUDY_NAME, storage=f"sqlite:///{out / 'study.db'}")
    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    if len(done) < 4:
        return {}
    try:
        return dict(optuna.importance.get_param_importances(
            study, evaluator=PedAnovaImportanceEvaluator()))
    except (ValueError, RuntimeError):  # e.g. every trial scored the same
        return {}


def plot_importance(imp: dict[str, float], path: Path, label: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    items = sorted(imp.items(), key=lambda kv: kv[1])
    fig, ax = plt.subplots(figsize=(5.5, 0.25 * max(4, len(items)) + 1))
    ax.barh([k for k, _ in items], [v for _, v in items], color="tab:green")
    ax.set_xlabel("importance (PED-ANOVA)")
    ax.set_title("knob importance" + label, fontsize=9)
    ax.tick_params(labelsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def first_query(strategy: Any, task_id: str, seed: int) -> tuple[np.ndarray, str]:
    """The image and the texts of the first query a strategy sends for a seeded scene."""
    from recovlm.prompting.builder import PromptBuilder, visual_elements_for
    from recovlm.prompting.strategy import get_strategy
    from recovlm.tasks.registry import make_task
    from recovlm.vlm.base import ImagePart

    s = get_strategy(strategy)
    env = make_task(task_id, key_visual_elements=visual_elements_for(s, task_id))
    env.set_element_style(s.element_style)
    try:
        q = PromptBuilder(env, s).plan(env.reset(seed))[0]
    finally:
        env.close()
    image = next(p.image for m in q.messages for p in m.parts if isinstance(p, ImagePart))
    text = "\n\n".join(t["text"] for t in q.texts())
    return np.asarray(image), text


def plot_prompts(panels: list[tuple[str, np.ndarray, str]], path: Path, label: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import textwrap

    fig, axes = plt.subplots(2, len(panels), figsize=(5.2 * len(panels), 8.6),
                             gridspec_kw={"height_ratios": [1, 1.25]})
    for col, (title, image, text) in enumerate(panels):
        axes[0, col].imshow(image)
        axes[0, col].set_title(title, fontsize=9)
        axes[0, col].axis("off")
        wrapped = "\n".join(textwrap.fill(p, 78) for p in text.splitlines())
        axes[1, col].text(0, 1, wrapped[:2600], va="top", family="monospace", fontsize=5.2)
        axes[1, col].axis("off")
    fig.suptitle("first query of the first train scene" + label, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _test_table(test: dict[str, Any]) -> str:
    rows = ["<tr><th>scenes</th><th>strategy</th><th>score (95% CI)</th><th>metrics (95% CI)</th>"
            "<th>USD/episode</th><th>n</th></tr>"]
    for level, by_name in test["levels"].items():
        for name, r in by_name.items():
            sc = r["score"]
            mets = "; ".join(f"{k} {v['mean']:.3f} [{v['ci95'][0]:.3f}, {v['ci95'][1]:.3f}]"
                             for k, v in r["metrics"].items())
            rows.append(f"<tr><td>{level}</td><td>{html.escape(name)}</td><td>{sc['mean']:.3f} "
                        f"[{sc['ci95'][0]:.3f}, {sc['ci95'][1]:.3f}]</td><td>{html.escape(mets)}"
                        f"</td><td>{r['cost_per_episode']:.4f}</td><td>{r['episodes']}</td></tr>")
    return "<table>" + "".join(rows) + "</table>"


def _ci(v: dict[str, Any], sign: str = "") -> str:
    return f"{v['mean']:{sign}.3f} [{v['ci95'][0]:{sign}.3f}, {v['ci95'][1]:{sign}.3f}]"


def _adaptive_section(adaptive: dict[str, Any] | None) -> str:
    """The instance-adaptive choice (empty where the run has none)."""
    if not adaptive:
        return ""
    if "skipped" in adaptive:
        return ("<h2>Instance-adaptive choice</h2><p>skipped: "
                f"{html.escape(adaptive['skipped'])}</p>")
    t = adaptive["test"]
    names = list(adaptive["strategies"])
    counts = adaptive["fit_label_counts"]
    cand = "".join(f"<li>{html.escape(n)}: best on {counts.get(n, 0)} of "
                   f"{len(adaptive['fit_labels'])} train and val scenes</li>" for n in names)
    head = "".join(f"<th>{html.escape(n)}</th>" for n in names)
    rows = "".join(f"<tr><td>{html.escape(r['task'])}</td><td>{r['seed']}</td>"
                   f"<td>{html.escape(r['pick'])}</td>"
                   + "".join(f"<td>{r['scores'][n]:.3f}</td>" for n in names) + "</tr>"
                   for r in t["per_scene"])
    verdict = adaptive["beats_single_best"]
    return (
        "<h2>Instance-adaptive choice</h2><p>A prompt per scene among the candidates, picked "
        "by a nearest-centroid rule on the pixels of the first frame, learnt on the train and "
        "val scenes; tested on the test seeds (clean scenes) against the single best (the "
        "winner) and the oracle (the best candidate on each scene: no rule can beat it).</p>"
        f"<p>candidates:</p><ul>{cand}</ul>"
        "<table><tr><th></th><th>score on the test seeds (95% CI)</th></tr>"
        f"<tr><td>single best</td><td>{_ci(t['single_best'])}</td></tr>"
        f"<tr><td>adaptive</td><td>{_ci(t['adaptive'])}</td></tr>"
        f"<tr><td>oracle</td><td>{_ci(t['oracle'])}</td></tr>"
        f"<tr><td>adaptive - single best (paired)</td><td>{_ci(t['difference'], '+')}</td></tr>"
        f"</table><p><b>Beats the single best: {html.escape(verdict)}</b> (yes only where the "
        "CI of the paired difference is above 0); "
        f"{adaptive['calls_sent']} calls sent, {adaptive['cached']} answered by the cache.</p>"
        "<p>the rule's picks:</p><table><tr><th>task</th><th>seed</th><th>pick</th>"
        f"{head}</tr>{rows}</table>")


def write_report(out: Path, result: dict[str, Any], log: Any = None) -> Path:
    """The four figures and ``report.html`` (see the module docstring)."""
    log = log or _log.info
    from recovlm.prompting.strategy import get_strategy

    out = Path(out)
    label = _label(result)
    plot_curve(result["trials"], out / "curve.png", label)
    front = plot_pareto(result["trials"], out / "pareto.png", label)
    imp = importances(out)
    if imp:
        plot_importance(imp, out / "importance.png", label)
    task = next(iter(result["tasks"]))
    seed = json.loads((out / "seeds.jsonl").read_text().splitlines()[0])["seed"]
    # the run's strategy.yaml in this folder (result.json's path is as the run was given
    # --out, relative to where it ran; the folder may be read from elsewhere later)
    winner = get_strategy(str(out / Path(result["strategy_file"]).name))
    panels = [(f"optimized ({Path(result['strategy_file']).name})", *first_query(winner, task, seed)),
              ("the paper's full", *first_query("full", task, seed))]
    plot_prompts(panels, out / "prompt.png", label)
    result = {**result, "pareto_trials": front, "importance": imp}
    page = REPORT_HTML.format(
        title="recovlm optimize" + html.escape(label), tasks=html.escape(", ".join(result["tasks"])),
        budget=html.escape(json.dumps(result["budget"])), front=front,
        planted=html.escape(json.dumps(result.get("planted"))),
        winner=html.escape(json.dumps(result["winner"], indent=1)),
        importance="" if not imp else '<img src="importance.png">',
        test=_test_table(result["test"]), seeds=result["test"]["seeds"],
        adaptive=_adaptive_section(result.get("adaptive")))
    path = out / "report.html"
    path.write_text(page, encoding="utf-8")
    log(f"report: {path}")
    return path


REPORT_HTML = """<!doctype html><html><head><meta charset="utf-8"><title>{title}</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:auto}} table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:3px 6px;font-size:13px}} img{{max-width:100%}}</style></head>
<body><h1>{title}</h1><p>tasks: {tasks}; spent: {budget}</p>
<h2>Held-out test seeds {seeds}</h2>{test}
{adaptive}
<h2>Search curve</h2><img src="curve.png">
<h2>Pareto front (score against cost)</h2><p>front trials: {front}</p><img src="pareto.png">
<h2>Knob importance</h2>{importance}
<h2>The winning prompt beside the paper's</h2><img src="prompt.png">
<h2>The winning strategy</h2><pre>{winner}</pre><p>planted-optimum check (fixture only): {planted}</p>
</body></html>
"""
