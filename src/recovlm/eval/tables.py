"""The paper's tables from a sweep folder, in Markdown and CSV, with 95% CIs and the paper's
own numbers beside ours.

Input: every ``DIR/<cell>/summary.json`` (and its ``episodes.jsonl`` for token, cost and
failure-type counts). Output at DIR's top level: ``table_I.{md,csv}`` (per model/policy: lego
distance, rotation angle, target-reach coverage, grasp 1D/2D/3D), ``table_II`` (target-reach
coverage and pixel distance per strategy), ``table_III`` (task-level D/A/P per failure type),
``costs`` (queries, tokens, cost, parse failures per cell) and ``tables.md`` (all of them).
The paper's numbers come from ``paper_results.yaml``.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from recovlm.eval.records import EpisodeLogError, Record, TrialRecord, read_records
from recovlm.eval.stats import wilson
from recovlm.skills.failures import SUITES


@lru_cache(maxsize=1)
def paper_results() -> dict[str, Any]:
    """The paper's numbers: ``paper_results.yaml``, with Table III's rows per failure type
    from the failure table (``recovlm/skills/failure_types.yaml``)."""
    from recovlm.skills.failures import paper_table_three_rows

    text = resources.files("recovlm.eval").joinpath("paper_results.yaml").read_text(encoding="utf-8")
    results = yaml.safe_load(text)
    results["table_III"]["failure_types"] = paper_table_three_rows()
    return results


@dataclass
class CellData:
    key: str
    path: Path
    summary: dict[str, Any]
    #: the cell's records, typed, the first copy of each key only
    records: list[Record] = field(default_factory=list)

    @property
    def trials(self) -> list[TrialRecord]:
        return [r for r in self.records if isinstance(r, TrialRecord)]

    @property
    def task(self) -> str:
        return self.summary.get("task", "")

    @property
    def policy(self) -> str:
        return self.summary.get("policy", "")

    @property
    def strategy(self) -> str | None:
        return self.summary.get("strategy")

    @property
    def wording(self) -> str:
        """Whose words asked the model: ``paper`` (the release's) or ``recovlm``; ``-`` for a
        policy that is not asked in words."""
        if not self.strategy:
            return "-"
        from recovlm.eval.runner import strategy_wording

        return (self.summary.get("wording")  # runs before it was recorded: from the strategy
                or strategy_wording(self.strategy, self.policy or None) or "recovlm")

    @property
    def base_strategy(self) -> str | None:
        """The strategy without its wording (``full+wording=paper`` -> ``full``)."""
        from recovlm.prompting.strategy import unworded

        return unworded(self.strategy) if self.strategy else None

    @property
    def model(self) -> str | None:
        """The model as the tables name it: with its server when that is not the official
        API ("openai:gpt-4o @ localhost:8000"), so no local server's rows read as GPT-4o."""
        from recovlm.vlm.urls import endpoint_label

        model, endpoint = self.summary.get("model"), self.summary.get("endpoint")
        return f"{model} @ {endpoint_label(endpoint)}" if model and endpoint else model

    @property
    def variation(self) -> str:
        """The scene variation level the cell ran at (runs from before levels: clean)."""
        return self.summary.get("variation") or "clean"

    @property
    def monitor(self) -> str | None:
        """The monitor watching the cell's policy (:mod:`recovlm.policies.monitored`), if any."""
        return self.summary.get("monitor")

    @property
    def label(self) -> str:
        parts = [self.policy]
        if self.strategy:
            parts.append(self.strategy)
        if self.model:
            parts.append(self.model)
        return " ".join(parts)


def _read_summary(path: Path) -> dict[str, Any]:
    """A cell's ``summary.json``, or one :class:`EpisodeLogError` line saying what is wrong
    with it (a damaged file is never skipped silently, nor a traceback)."""
    fix = "rerun the cell with --resume to write it again, or remove the cell's folder"
    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as err:
        raise EpisodeLogError(f"{path} cannot be read ({type(err).__name__}: "
                              f"{str(err)[:80]}); {fix}") from None
    if not isinstance(summary, dict):
        raise EpisodeLogError(f"{path} holds a {type(summary).__name__}, not a summary; {fix}")
    metrics = summary.get("metrics", {})
    bad = None if isinstance(metrics, dict) else "metrics"
    for name, m in (metrics.items() if isinstance(metrics, dict) else ()):
        ci = m.get("ci95") if isinstance(m, dict) else None
        if not (isinstance(m, dict) and isinstance(m.get("mean"), (int, float, type(None)))
                and (ci is None or (isinstance(ci, list) and len(ci) == 2
                                    and all(isinstance(v, (int, float, type(None))) for v in ci)))):
            bad = f"metrics.{name}"
            break
    for key in ("task", "policy"):
        if not isinstance(summary.get(key, ""), str):
            bad = bad or key
    if bad:
        raise EpisodeLogError(f"{path}: {bad} is not what recovlm writes there; {fix}")
    return summary


def load_cells(root: Path, with_episodes: bool = True) -> list[CellData]:
    cells = []
    root = Path(root)
    # a sweep folder (one sub-folder per cell), or a single `recovlm run` folder
    paths = [root / "summary.json"] if (root / "summary.json").exists() else sorted(root.glob("*/summary.json"))
    for summary_path in paths:
        summary = _read_summary(summary_path)
        records = read_records(summary_path.parent / "episodes.jsonl") if with_episodes else []
        seen, unique = set(), []
        for r in records:  # the first copy of a key (an episode; a trial and repeat) only
            if r.key in seen:
                continue
            seen.add(r.key)
            unique.append(r)
        cells.append(CellData(summary_path.parent.name, summary_path.parent, summary, unique))
    return cells


# ------------------------------------------------------------------------------ formatting
def _num(x: float | None, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "n/a"
    return f"{x:.{digits}g}" if abs(x) < 1000 else f"{x:.0f}"


def fmt_metric(name: str, m: dict[str, Any] | None) -> str:
    """``mean [lo, hi]``; rates as ``k/n [lo%, hi%]``; coverage in percent."""
    if not m or not m.get("n"):
        return "-"
    lo, hi = m.get("ci95", [math.nan, math.nan])
    if "count" in m:
        return f"{m['count']}/{m['n']} [{100 * lo:.0f}%, {100 * hi:.0f}%]"
    if name == "coverage":
        return f"{100 * m['mean']:.2f}% [{100 * lo:.1f}, {100 * hi:.1f}]"
    return f"{_num(m['mean'])} [{_num(lo)}, {_num(hi)}]"


def fmt_paper(name: str, v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, list):
        return f"{v[0]}/{v[1]}"
    if name == "coverage":
        return f"{100 * v:.2f}%"
    return _num(float(v))


@dataclass
class Table:
    name: str
    title: str
    header: list[str]
    rows: list[list[str]]
    notes: list[str] = field(default_factory=list)
    long: list[dict[str, Any]] = field(default_factory=list)  # machine-readable rows for CSV

    def markdown(self) -> str:
        out = [f"### {self.title}", "", "| " + " | ".join(self.header) + " |",
               "|" + "|".join("---" for _ in self.header) + "|"]
        out += ["| " + " | ".join(r) + " |" for r in self.rows]
        if not self.rows:
            out.append("| " + " | ".join(["(no results)"] + [""] * (len(self.header) - 1)) + " |")
        out += [""] + [f"- {n}" for n in self.notes]
        return "\n".join(out) + "\n"

    def csv(self) -> str:
        buf = io.StringIO()
        cols = ["table", "row", "source", "column", "mean", "ci_lo", "ci_hi", "count", "n", "text"]
        w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for r in self.long:
            w.writerow({"table": self.name, **r})
        return buf.getvalue()


def _long(row: str, source: str, column: str, m: dict[str, Any] | None, text: str) -> dict[str, Any]:
    m = m or {}
    ci = m.get("ci95") or [None, None]
    return {"row": row, "source": source, "column": column, "mean": m.get("mean"),
            "ci_lo": ci[0], "ci_hi": ci[1], "count": m.get("count"), "n": m.get("n"), "text": text}


# ------------------------------------------------------------------------------ Table I
def table_one(cells: list[CellData]) -> Table:
    spec = paper_results()["table_I"]
    cols = spec["columns"]
    header = (["model / policy", "wording", "source"] + [c["label"] for c in cols.values()]
              + ["variation"])
    motion = [c for c in cells if c.task in {v["task"] for v in cols.values()}]
    groups: dict[tuple, dict[str, CellData]] = {}
    for c in motion:
        policy = f"{c.policy} watched by {c.monitor}" if c.monitor else c.policy
        groups.setdefault((policy, c.base_strategy, c.model, c.wording, c.variation),
                          {})[c.task] = c
    rows, long = [], []
    level_order = {"clean": 0, "mild": 1, "hard": 2}
    for (policy, strategy, model, wording, level), by_task in sorted(
            groups.items(), key=lambda kv: (*(str(x) for x in kv[0][:4]),
                                            level_order.get(kv[0][4], 9))):
        label = " ".join(x for x in (policy, strategy, model) if x)
        if policy == "pivot":  # its own prompt: no strategy
            label = ("PIVOT, ceiling of the words (literal answerer)"
                     if str(model).startswith("literal") else f"PIVOT {model}")
        elif str(model).startswith("literal") and " watched by " in policy:
            label = f"{policy} (corrector: {strategy}, literal answerer)"
        elif str(model).startswith("literal"):  # the ceiling of the words, not a model
            label = f"ceiling of the words ({strategy}, literal answerer)"
        if level != "clean":
            label = f"{label} [{level}]"
        row = [label, wording, "ours"]
        for col, c in cols.items():
            cell = by_task.get(c["task"])
            m = cell.summary["metrics"].get(c["metric"]) if cell else None
            text = fmt_metric(c["metric"], m)
            row.append(text)
            long.append(_long(label, "ours", col, m, text))
        rows.append(row + [level])
    for p in spec["rows"]:
        row = [p["label"], "paper" if "GPT" in p["label"] else "-", "paper"]
        for col, c in cols.items():
            v = p["values"].get(col)
            row.append(fmt_paper(c["metric"], v))
            mean = v[0] / v[1] if isinstance(v, list) else v
            long.append({"row": p["label"], "source": "paper", "column": col, "mean": mean,
                         "count": v[0] if isinstance(v, list) else None,
                         "n": v[1] if isinstance(v, list) else None, "text": fmt_paper(c["metric"], v)})
        rows.append(row + ["real robot"])
    ceiling_row = _ceiling_row(cols, motion, long)
    if ceiling_row:
        rows.append(ceiling_row)
    notes = ["Ours: mean over episodes with a 95% CI (bootstrap for distances, Wilson for rates).",
             "Paper: GPT-4o with all optimizations and OpenVLA, 10 random starts per task.",
             "Ceiling: what a perfect controller is sure of under the shrinking-step protocol "
             "(its worst case, half the last step off; target-reach's 58% is that case, "
             "a perfect controller's mean is higher)."]
    oracle = sorted({x.task for x in motion if x.summary.get("detector_is_oracle")})
    if oracle:
        notes.append(f"Detector boxes in {', '.join(oracle)} come from an oracle detector (exact "
                     "boxes from MuJoCo's segmentation), not a learned one like the paper's Detic.")
    missing = [c["task"] for c in cols.values() if not any(x.task == c["task"] for x in motion)]
    if missing:
        notes.append(f"No results for: {', '.join(missing)}.")
    return Table("table_I", "Table I: motion-level tasks", header, rows, notes, long)


def _ceiling_row(cols: dict, motion: list[CellData], long: list[dict]) -> list[str] | None:
    """Table I's row of what a perfect controller reaches (``None``: no cell says)."""
    row = ["perfect controller (ceiling)", "-", "geometry"]
    any_ceiling = False
    for col, c in cols.items():
        v = next((x.summary.get("ceiling", {}).get(c["metric"]) for x in motion
                  if x.task == c["task"] and c["metric"] in x.summary.get("ceiling", {})), None)
        any_ceiling |= v is not None
        text = "-" if v is None else (f"{100 * v:.2f}%" if c["metric"] == "coverage" else _num(v))
        row.append(text)
        if v is not None:
            long.append({"row": "ceiling", "source": "ceiling", "column": col, "mean": v,
                         "text": text})
    return row + ["-"] if any_ceiling else None


# ------------------------------------------------------------------------------ Table II
def table_two(cells: list[CellData]) -> Table:
    spec = paper_results()["table_II"]
    order = {r["strategy"]: i for i, r in enumerate(spec["rows"])}
    paper = {r["strategy"]: r for r in spec["rows"]}
    header = ["strategy", "wording", "policy / model", "coverage (ours)", "pixel distance (ours)",
              "coverage (paper)", "pixel distance (paper)", "best-step coverage (ours)", "variation"]
    tr = [c for c in cells if c.task == spec["task"]]
    tr.sort(key=lambda c: (c.policy != "vlm", order.get(c.base_strategy, 99), c.wording,
                           str(c.model), {"clean": 0, "mild": 1, "hard": 2}.get(c.variation, 9)))
    rows, long = [], []
    for c in tr:
        cov = c.summary["metrics"].get("coverage")
        px = c.summary["metrics"].get("pixel_distance")
        best = c.summary.get("best_step_metrics", {}).get("coverage")
        p = paper.get(c.base_strategy) if c.policy == "vlm" else None
        label = (paper[c.base_strategy]["label"] if c.base_strategy in paper
                 else (c.strategy or "-"))
        who = " ".join(x for x in (c.policy, c.model) if x)
        if str(c.model).startswith("literal"):
            who = "ceiling of the words (literal answerer)"
        if c.policy == "pivot":  # PIVOT's own prompt, not a strategy of the paper's
            label, who = "PIVOT (its own visual prompt)", who if c.model else "pivot"
        rows.append([label, c.wording, who, fmt_metric("coverage", cov),
                     fmt_metric("pixel_distance", px),
                     fmt_paper("coverage", p["coverage"]) if p else "-",
                     fmt_paper("pixel_distance", p["pixel_distance"]) if p else "-",
                     fmt_metric("coverage", best), c.variation])
        long += [_long(f"{label} | {c.wording} | {who}", "ours", "coverage", cov, rows[-1][3]),
                 _long(f"{label} | {c.wording} | {who}", "ours", "pixel_distance", px,
                       rows[-1][4])]
    for r in paper.values():
        long += [{"row": r["label"], "source": "paper", "column": "coverage", "mean": r["coverage"],
                  "text": fmt_paper("coverage", r["coverage"])},
                 {"row": r["label"], "source": "paper", "column": "pixel_distance",
                  "mean": r["pixel_distance"], "text": str(r["pixel_distance"])}]
    if not any(c.policy == "vlm" for c in tr):
        for r in paper.values():
            rows.append([r["label"], "paper", f"paper only ({spec['model']})", "-", "-",
                         fmt_paper("coverage", r["coverage"]), str(r["pixel_distance"]), "-",
                         "real robot"])
    ceiling = next((c.summary.get("ceiling") for c in tr if c.summary.get("ceiling")), None)
    notes = ["Paper: GPT-4o on Target Reach, 10 episodes per row.",
             "Geometry as the paper's: the goal box drawn around the cube as seen at the goal "
             "(a red square of half its width inside), coverage and pixel distance measured in "
             "the frame; pixels are those of a frame where the box is 52 px wide, as in the "
             "release's (target-reach-wide is recovlm's 12 cm goal, not in this table).",
             "Wording: paper = the release's prompts and parsing (two directions per axis, no "
             "'aligned', free text read by keywords); recovlm = recovlm's (sizes, the step, "
             "what each action does, 'aligned' with its tolerance, JSON)."]
    if ceiling:
        notes.append("Ceiling of a perfect controller: " + ", ".join(
            f"{k} {fmt_paper(k, v)}" for k, v in ceiling.items()))
    return Table("table_II", "Table II: prompt-strategy ablation on Target Reach", header, rows, notes, long)


# ------------------------------------------------------------------------------ Table III
def match_failure_type(raw: str, suite: str | None = None) -> dict[str, Any] | None:
    """Our failure-type label -> the paper's entry (by number, id or name)."""
    types = paper_results()["table_III"]["failure_types"]
    norm = re.sub(r"[^a-z0-9]+", "_", raw.lower()).strip("_")
    for t in types:
        names = {re.sub(r"[^a-z0-9]+", "_", a.lower()) for a in [t["name"], *t["aliases"]]}
        if norm in names or norm == str(t["id"]):
            return t
    digits = re.findall(r"\d+", raw)
    if digits:
        n = int(digits[0])
        for t in types:
            if t["id"] == n:
                return t
    return None


def _rate(eps: list[Record], metric: str) -> dict[str, Any]:
    vals = [ep.metrics.get(metric) for ep in eps]
    vals = [float(v) for v in vals if v is not None]
    k, n = int(round(sum(vals))), len(vals)
    return {"mean": k / n if n else math.nan, "count": k, "n": n, "ci95": list(wilson(k, n))}


#: Table III's columns: (metric, header); A and P as the paper grades them first
TABLE3_COLUMNS = (("detection", "D"), ("analysis", "A (judge)"),
                  ("analysis_closed", "A closed set"), ("planning", "P (rebuilds)"),
                  ("planning_minimal", "P minimal"), ("recovered", "R (executed)"),
                  ("agreement", "verifier = physics"))


def cell_mode(c: CellData) -> str:
    """How a task-level cell ran, in words: who judged A, the sampling, the repeats."""
    s = c.summary
    mode = s.get("mode") or {}
    judge = mode.get("judge", s.get("judge"))
    self_judged = bool(judge) and judge == s.get("model")
    parts = [(f"judge {judge} (self-judged: the model grades its own analysis)" if self_judged
              else f"judge {judge}") if judge else "A by closed set (no judge)"]
    agree = s.get("judge_agreement")
    if agree and agree.get("n"):
        parts.append(f"rule judge agrees {agree['agree']}/{agree['n']}")
    if c.wording == "paper":
        parts.append("the release's words")
    if mode.get("sampling"):
        parts.append(f"sampling {mode['sampling']}")
    reps = int(mode.get("repeats", s.get("repeats", 1)) or 1)
    parts.append(f"{reps} repeat{'s' if reps != 1 else ''}")
    if mode.get("closed_set"):
        parts.append(f"closed set by {mode['closed_set']}")
    return ", ".join(parts)


def _repeat_spread(eps: list[TrialRecord], metric: str) -> str:
    """`` (per repeat mean ± sd, min-max)`` when the records hold several repeats."""
    reps = sorted({ep.repeat for ep in eps})
    if len(reps) < 2:
        return ""
    rates = []
    for r in reps:
        vals = [float(ep.metrics[metric]) for ep in eps
                if ep.repeat == r and metric in ep.metrics]
        if vals:
            rates.append(sum(vals) / len(vals))
    if len(rates) < 2:
        return ""
    mean = sum(rates) / len(rates)
    sd = math.sqrt(sum((x - mean) ** 2 for x in rates) / (len(rates) - 1))
    return f"; per repeat {100 * mean:.0f}% ± {100 * sd:.0f} ({100 * min(rates):.0f}-{100 * max(rates):.0f}%)"


def _dap_cells(eps: list[TrialRecord], key: str, long: list[dict]) -> list[str]:
    out = []
    for metric, _ in TABLE3_COLUMNS:
        m = _rate(eps, metric)
        text = fmt_metric(metric, m) + (_repeat_spread(eps, metric) if m["n"] else "")
        out.append(text)
        long.append(_long(key, "ours", metric, m, text))
    return out


def _paper_dap(d: dict[str, Any], what: str) -> str:
    return f"{d['D']} / {d['A']} / {d['P']} ({what}, of {d['n']})"


#: what Table III's columns and the paper's summary mean, printed under the table
TABLE3_NOTES = (
    "D: said there is a failure. A (judge): the free-text analysis names the true failure, "
    "as judged against the ground truth by the cell's judge (the paper's A; the model is "
    "never shown the list of failure types). A closed set: the failure id it picks from "
    "the list, asked after everything else on a branch of the conversation. "
    "P (rebuilds): the failure was detected and the plan, executed on the symbolic state "
    "with every skill succeeding, meets every precondition and rebuilds the reference (the "
    "paper's P). P minimal: and no more Pick/Place/Sweep skills than a shortest recovery "
    "(the paper's 'irrelevant extra skills' as a rule; extra moves are tolerated).",
    "R (executed): the plan (the first answer), executed by the simulated Kinova from "
    "the trial's failure state, leaves every reference brick within half a stud of its "
    "slot, of the right colour and upright, nothing else on the baseplate, and the "
    "gripper holding what the reference holds (not in the paper, which stopped at P). "
    "verifier = physics: the verifier's prediction for every executed plan (first and "
    "replanned) equals the physical outcome; each disagreement is in summary.json.",
    "Samples: trials x repeats; with several repeats each cell also gives the mean, "
    "standard deviation and range of the per-repeat rates.",
    "The paper's 15 per type are 3 structure sets x 5 samples; here 3 sets x 5 rendered "
    "seeds (x repeats).")


def table_three(cells: list[CellData]) -> Table:
    """Table III: per failure type, suite total and summary, our D / A / P beside the paper's."""
    spec = paper_results()["table_III"]
    header = ["failure type", "suite", "policy / strategy / model", "variation", "mode", "samples",
              *(h for _, h in TABLE3_COLUMNS), "paper D / A / P"]
    task_level_cells = [c for c in cells if c.task in SUITES]
    rows: list[list[str]] = []
    long: list[dict[str, Any]] = []
    runs: dict[tuple, list[CellData]] = {}  # (run label, level, mode, original) -> its cells
    for cell in task_level_cells:
        run = (_run_label(cell), cell.variation, cell_mode(cell), cell.strategy == "original")
        runs.setdefault(run, []).append(cell)
        rows += _cell_rows(cell, run, spec, long)
    for run, run_cells in runs.items():  # the paper's Summary row: both suites
        rows.append(_summary_row(run, run_cells, spec, long))
    long += _paper_long_rows(spec)
    paper_total, paper_original = spec["total"], spec["original_prompt_total"]
    if not task_level_cells:
        rows += _paper_only_rows(spec)
    notes = [f"Paper Summary (of {paper_total['n']}): optimized prompt D/A/P "
             f"{paper_total['D']}/{paper_total['A']}/{paper_total['P']}; original prompt "
             f"{paper_original['D']}/{paper_original['A']}/{paper_original['P']} (the paper "
             "gives the original prompt's totals only, so its per-type cells are empty).",
             *TABLE3_NOTES]
    if not task_level_cells:
        notes.append("No task-level results in this sweep.")
    return Table("table_III", "Table III: task-level failure detection, analysis and planning",
                 header, rows, notes, long)


def _run_label(cell: CellData) -> str:
    return " ".join(x for x in (cell.policy, cell.strategy, cell.model) if x)


def _paper_order(item: tuple[str, list]) -> tuple:
    """Failure types in the paper's numbering; unknown labels after them, by name."""
    paper_row = match_failure_type(item[0])
    return (paper_row["id"] if paper_row else 99, item[0])


def _cell_rows(cell: CellData, run: tuple, spec: dict[str, Any],
               long: list[dict[str, Any]]) -> list[list[str]]:
    """A task-level cell's rows: one per failure type (success trials as false alarms), then
    the suite's total over its failure trials."""
    label, level, mode, original = run
    by_type: dict[str, list[TrialRecord]] = {}
    for ep in cell.trials:
        by_type.setdefault(ep.true_type or "unlabelled", []).append(ep)
    rows = []
    for raw, eps in sorted(by_type.items(), key=_paper_order):
        paper_row = match_failure_type(raw)
        if original:  # the paper gives the original prompt's totals only
            paper = "- (paper: totals only)" if paper_row else "-"
        else:
            paper = (f"{paper_row['D']} / {paper_row['A']} / {paper_row['P']}" if paper_row
                     else "-")
        name = f"({paper_row['id']}) {paper_row['name']}" if paper_row else (
            "no failure (success trials)" if raw == "none" else raw)
        if raw == "none":  # success trials: what matters is a false alarm, not D/A/P
            false_alarms = _rate(eps, "false_alarm")
            rows.append([name, cell.task, label, level, mode, str(len(eps)),
                         "false alarms " + fmt_metric("false_alarm", false_alarms),
                         *["-"] * (len(TABLE3_COLUMNS) - 1), "not measured"])
            long.append(_long(f"{name} | {label}", "ours", "false_alarm", false_alarms,
                              fmt_metric("false_alarm", false_alarms)))
            continue
        rows.append([name, cell.task, label, level, mode, str(len(eps)),
                     *_dap_cells(eps, f"{name} | {label} | {level}", long), paper])
    failure_trials = [ep for ep in cell.trials if ep.true_type != "none"]
    suite_types = [t for t in spec["failure_types"] if t["suite"] == cell.task]
    paper_suite = {k: sum(t[k] for t in suite_types) for k in ("D", "A", "P")}
    paper_suite["n"] = spec["n_per_type"] * len(suite_types)
    rows.append([f"**total {cell.task} (failure trials)**", cell.task, label, level, mode,
                 str(len(failure_trials)),
                 *_dap_cells(failure_trials, f"total {cell.task} | {label} | {level}", long),
                 "-" if original else _paper_dap(paper_suite, "optimized")])
    return rows


def _summary_row(run: tuple, run_cells: list[CellData], spec: dict[str, Any],
                 long: list[dict[str, Any]]) -> list[str]:
    """One run's failure trials over both suites (or the one it ran), beside the paper's."""
    label, level, mode, original = run
    suites = sorted({c.task for c in run_cells})
    failure_trials = [ep for c in run_cells for ep in c.trials if ep.true_type != "none"]
    title = "**Summary (pick + place)**" if len(suites) == 2 else \
        f"**Summary ({suites[0]} only)**"
    paper = (_paper_dap(spec["original_prompt_total"], "original prompt") if original
             else _paper_dap(spec["total"], "optimized"))
    return [title, " + ".join(suites), label, level, mode, str(len(failure_trials)),
            *_dap_cells(failure_trials, f"summary | {label} | {level} | {mode}", long), paper]


def _paper_long_rows(spec: dict[str, Any]) -> list[dict[str, Any]]:
    """The paper's counts in the long (CSV) form: per failure type, then both summaries."""
    per_type = spec["n_per_type"]
    long = [{"row": f"({t['id']}) {t['name']}", "source": "paper", "column": col,
             "count": t[col], "n": per_type, "mean": t[col] / per_type,
             "text": f"{t[col]}/{per_type}"}
            for t in spec["failure_types"] for col in ("D", "A", "P")]
    for label, d in (("summary (optimized prompt)", spec["total"]),
                     ("summary (original prompt)", spec["original_prompt_total"])):
        long += [{"row": label, "source": "paper", "column": col, "count": d[col],
                  "n": d["n"], "mean": d[col] / d["n"], "text": f"{d[col]}/{d['n']}"}
                 for col in ("D", "A", "P")]
    return long


def _paper_only_rows(spec: dict[str, Any]) -> list[list[str]]:
    """Table III with no task-level cell in the sweep: the paper's rows alone."""
    empty = ["-"] * len(TABLE3_COLUMNS)
    rows = [[f"({t['id']}) {t['name']}", t["suite"], "paper only (gpt-4o, optimized)",
             "real robot", "-", str(spec["n_per_type"]), *empty,
             f"{t['D']} / {t['A']} / {t['P']}"] for t in spec["failure_types"]]
    total, original = spec["total"], spec["original_prompt_total"]
    rows.append(["**Summary**", " + ".join(SUITES), "paper only (gpt-4o)", "real robot",
                 "-", str(total["n"]), *empty,
                 f"{_paper_dap(total, 'optimized')}; {_paper_dap(original, 'original prompt')}"])
    return rows


# ------------------------------------------------------------------------------ costs
def table_costs(cells: list[CellData]) -> Table:
    header = ["cell", "episodes / trials", "steps", "queries", "input tokens", "output tokens",
              "cost (USD)", "parse failures", "policy errors", "episode time, summed (s)"]
    rows, long = [], []
    tot = {"q": 0, "i": 0, "o": 0, "c": 0.0, "p": 0, "e": 0, "cost_known": True}
    for c in cells:
        q = i = o = pf = errs = steps = 0
        cost, known = 0.0, True
        wall = 0.0
        for ep in c.records:
            steps += ep.n_steps
            wall += ep.wall_s or 0
            pf += ep.parse_failures
            errs += ep.policy_errors
            for call in ep.calls():
                q += 1
                i += call.input_tokens
                o += call.output_tokens
                if call.cost_usd is None:
                    known = known and not (call.input_tokens or call.output_tokens)
                else:
                    cost += call.cost_usd
        pf = max(pf, c.summary.get("parse_failures", 0) or 0)
        cost_text = f"{cost:.4f}" if known else (f">= {cost:.4f} (unknown prices)" if cost else "unknown")
        rows.append([c.key, str(len(c.records) or c.summary.get("episodes", 0)), str(steps), str(q),
                     str(i), str(o), cost_text, str(pf), str(errs), f"{wall:.1f}"])
        long.append({"row": c.key, "source": "ours", "column": "usage", "text": ";".join(
            f"{k}={v}" for k, v in zip(header[1:], rows[-1][1:]))})
        tot["q"] += q
        tot["i"] += i
        tot["o"] += o
        tot["c"] += cost
        tot["p"] += pf
        tot["e"] += errs
        tot["cost_known"] &= known
    rows.append(["**total**", "", "", str(tot["q"]), str(tot["i"]), str(tot["o"]),
                 f"{tot['c']:.4f}" if tot["cost_known"] else f">= {tot['c']:.4f}",
                 str(tot["p"]), str(tot["e"]), ""])
    return Table("costs", "Model usage: queries, tokens, cost and parse failures", header, rows,
                 ["Cost from the backend's estimate per call (prices.json); cached answers carry "
                  "the usage recorded when first obtained.",
                  "Task-level cells: one query per conversation turn of each trial (steps: -).",
                  "Episode time, summed: each episode's (or trial's) own wall time, added up; "
                  "episodes run side by side, so it is more than the sweep took (status.json has "
                  "the sweep's wall time)."],
                 long)


def table_other_kinds(cells: list[CellData]) -> list[Table]:
    """One table per kind of job beyond the paper's (:mod:`recovlm.eval.kinds`: the monitored
    builds, a kind a user added): a row per cell, a column per metric of its summary, each
    shown as its kind declares it (a rate as k/n with its Wilson interval)."""
    from recovlm.eval.kinds import job_kind, kind_of_task

    by_kind: dict[str, list[CellData]] = {}
    for c in cells:
        kind = kind_of_task(c.task)
        if kind not in ("motion", "task-level"):
            by_kind.setdefault(kind, []).append(c)
    tables = []
    for kind, kcells in sorted(by_kind.items()):
        declared = {m.name: m for m in job_kind(kind).metrics}
        names = list(dict.fromkeys(n for c in kcells for n in c.summary.get("metrics", {})))
        header = ["cell", "jobs", *names]
        rows = [[c.key, str(c.summary.get("episodes", len(c.records))),
                 *(fmt_metric(n, c.summary["metrics"].get(n)) for n in names)] for c in kcells]
        notes = [f"{n}: {declared[n].type}" + (f" ({declared[n].unit})" if declared[n].unit
                                               else "")
                 for n in names if n in declared]
        tables.append(Table(f"table_{kind.replace('-', '_')}", f"Jobs of kind {kind}", header,
                            rows, notes))
    return tables


#: a monitor's columns (:meth:`recovlm.policies.monitored.MonitoredPolicy.episode_metrics`)
MONITOR_COLUMNS = ("failure_injected", "detection", "false_alarm", "detection_delay_steps",
                   "recovered", "model_calls")


def table_monitors(cells: list[CellData]) -> list[Table]:
    """A row per watched cell: how often a failure came, was seen, was a false alarm, how
    late it was seen and whether the corrector undid it; none when no cell is watched."""
    watched = [c for c in cells if "failure_injected" in c.summary.get("metrics", {})]
    if not watched:
        return []
    header = ["cell", "base policy", "monitor", "corrector", "episodes", "failures injected",
              "detected", "false alarms", "delay (steps)", "recovered", "model calls / episode"]
    rows = [[c.key, c.policy, c.monitor or "-",
             " ".join(x for x in (c.strategy, c.model) if x) or "reference",
             str(c.summary.get("episodes", len(c.records))),
             *(fmt_metric(n, c.summary["metrics"].get(n)) for n in MONITOR_COLUMNS)]
            for c in watched]
    notes = ["Detected: of the episodes with a failure injected, an alarm at or after its step. "
             "False alarms: an alarm before any failure (of every episode). Delay: steps from "
             "the failure to the alarm. Recovered: after the takeover the task's headline "
             "metric ended better than at the alarm (a grasp: succeeded)."]
    return [Table("table_monitors", "Monitors: failures injected, detected and recovered",
                  header, rows, notes)]


def all_tables(root: Path) -> list[Table]:
    cells = load_cells(root)
    return [table_one(cells), table_two(cells), table_three(cells), table_costs(cells),
            *table_monitors(cells), *table_other_kinds(cells)]


def write_tables(root: Path) -> list[Table]:
    """Write ``table_*.md/.csv``, ``costs.*`` and ``tables.md`` under ``root``."""
    root = Path(root)
    tables = all_tables(root)
    for t in tables:
        (root / f"{t.name}.md").write_text(t.markdown(), encoding="utf-8")
        (root / f"{t.name}.csv").write_text(t.csv(), encoding="utf-8")
    (root / "tables.md").write_text("\n".join(t.markdown() for t in tables), encoding="utf-8")
    return tables
