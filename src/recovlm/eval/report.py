"""``recovlm report DIR``: ``report.html`` and ``report.md`` for a sweep (or a single run folder).

The report is a folder, not a file: everything the HTML shows lives inside DIR and is
referenced by relative paths, so DIR must be moved, copied or zipped as a whole (the HTML
alone shows no images); ``--single-file`` also writes ``report_single.html``, the same page
with every image embedded as a data URI (frames downscaled, GIFs written again smaller), which
opens alone. It holds the tables, matplotlib plots of each metric against the step
(mean over episodes, per policy/strategy, per task), a confusion matrix of failure types for
task-level cells, an animated GIF of every episode's annotated frames (downscaled; ``gif_episodes``
caps the number per cell), and a browser: per motion episode each step's images, the model's
analysis and answers from ``steps[].queries`` and the chosen action; per task-level trial the
reference and observation images, each conversation turn (question and answer), the
structured summary, the grade (D/A/P with the verifier's reason), the verified replanning
rounds and the true against the named failure type. Generated files go to
``DIR/report_assets/`` (task-level trial images are copied there, downscaled, since suite
records point into the trial cache outside DIR). Templates are package data in
``recovlm/report/``.
"""

from __future__ import annotations

import html
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from recovlm.eval.records import is_trial
from recovlm.eval.tables import CellData, Table, all_tables, load_cells, write_tables

ASSETS = "report_assets"


class ReportError(RuntimeError):
    """The folder holds nothing to report on."""


# ------------------------------------------------------------------------------ plots
def _series(ep: dict[str, Any], name: str) -> list[float]:
    vals = [ep.get("start_metrics", {}).get(name)]
    vals += [s.get("metrics", {}).get(name) for s in ep.get("steps", [])]
    out, last = [], math.nan
    for v in vals:
        last = float(v) if v is not None else last
        out.append(last)
    return out


def metric_plots(cells: list[CellData], assets: Path) -> list[dict[str, str]]:
    """One PNG per motion task: each metric against the step, one line per cell."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figures = []
    tasks = sorted({c.task for c in cells if any(ep.get("steps") for ep in c.episodes)})
    for task in tasks:
        tcells = [c for c in cells if c.task == task and c.episodes]
        names = sorted({n for c in tcells for ep in c.episodes for n in ep.get("start_metrics", {})})
        if not names:
            continue
        fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 3.2), squeeze=False)
        for ax, name in zip(axes[0], names):
            for c in tcells:
                series = [_series(ep, name) for ep in c.episodes]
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


def _predicted_type(ep: dict[str, Any]) -> str | None:
    """The failure type a task-level record's recoverer named, as its kind reads it (older
    records: from their summary); None for a motion episode."""
    from recovlm.eval.kinds import job_kind

    return job_kind("task-level").predicted_type(ep) if is_trial(ep) else None


_TAIL = ("none", "other", "no_answer")


def _type_order(label: str) -> tuple:
    """Failure types in the paper's order (1-8), then none, other, no_answer, then the rest."""
    from recovlm.eval.tables import match_failure_type

    if label in _TAIL:
        return (100 + _TAIL.index(label), label)
    t = match_failure_type(label)
    return (t["id"] if t else 200, label)


def confusion_matrix(episodes: list[dict[str, Any]]) -> tuple[list[str], list[str], np.ndarray] | None:
    """(true types, predicted types, counts) of a task-level cell; None when nothing to show.

    The predicted axis always has ``none`` and ``other`` besides the true types, so a miss
    and a wrong name are visible; the diagonal is the closed-set count (analysis_closed).
    """
    from recovlm.eval.tables import failure_type_of

    pairs = [(failure_type_of(ep), _predicted_type(ep)) for ep in episodes]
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
        cm = confusion_matrix(c.episodes)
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


# ------------------------------------------------------------------------------ GIFs
def _frame_lists(ep: dict[str, Any]) -> list[tuple[dict[str, str], str]]:
    """Each frame set of an episode (camera -> file) with its caption: the episode, the step,
    the action and the model's first answer, as the frame shows what the policy saw."""
    index = ep.get("episode")
    out = [(ep.get("start_frames") or {}, f"episode {index} · start")]
    for s in ep.get("steps", []):
        queries = [q for q in s.get("queries") or [] if q.get("answer")]
        decided = [q for q in queries if isinstance(q.get("parsed"), dict)]  # the decision's
        answer = _short_answer((decided or queries)[0]) if queries else ""
        caption = f"episode {index} · step {s.get('step')}: {s.get('action') or '-'}"
        if answer:
            caption += f" · {answer}"
        out.append((s.get("frames") or {}, caption))
    return [(f, c) for f, c in out if f]


def _short_answer(q: dict[str, Any]) -> str:
    """A query's answer in a few words: its parsed fields' values, else its text's first line."""
    parsed = q.get("parsed")
    if isinstance(parsed, dict):
        values = [str(v) for v in parsed.values() if isinstance(v, (str, int, float, bool))]
        if values:
            return ", ".join(values)
    lines = str(q.get("answer") or "").strip().splitlines()
    return lines[0] if lines else ""


GIF_WIDTH = 240  # pixels per camera
GIF_FRAME_S = 0.4  # seconds per frame
CAPTION_PX = 14  # the strip under each frame with its caption


def _captioned(image: np.ndarray, caption: str) -> np.ndarray:
    """``image`` with a white strip under it holding ``caption`` (clipped to the width)."""
    from PIL import Image, ImageDraw

    h, w = image.shape[:2]
    out = Image.new("RGB", (w, h + CAPTION_PX), "white")
    out.paste(Image.fromarray(image), (0, 0))
    draw = ImageDraw.Draw(out)
    text = caption
    while text and draw.textlength(text) > w - 4:
        text = text[:-2] + "…" if len(text) > 2 else ""
    draw.text((2, h + 2), text, fill="black")
    return np.asarray(out)


def episode_gif(cell_dir: Path, ep: dict[str, Any], path: Path, width: int = GIF_WIDTH,
                frame_s: float = GIF_FRAME_S) -> bool:
    """An animated GIF of the episode's frames (cameras side by side, downscaled), each frame
    captioned with its step, the action taken and the model's answer."""
    import imageio.v3 as iio
    from PIL import Image

    images = []
    for frames, caption in _frame_lists(ep):
        row = []
        for cam in sorted(frames):
            f = cell_dir / frames[cam]
            if not f.exists():
                continue
            im = Image.open(f).convert("RGB")
            h = max(1, round(im.height * width / im.width))
            row.append(np.asarray(im.resize((width, h), Image.BILINEAR)))
        if row:
            hmin = min(r.shape[0] for r in row)
            images.append(_captioned(np.concatenate([r[:hmin] for r in row], axis=1), caption))
    if not images:
        return False
    shape = images[0].shape
    images = [im for im in images if im.shape == shape]
    iio.imwrite(path, np.stack(images), extension=".gif", duration=int(1000 * frame_s), loop=0)
    return True


# ------------------------------------------------------------------------------ browser
def _message_texts(q: dict[str, Any]) -> list[str]:
    """Each message of a query as text (its role, its parts; an image as its camera)."""
    texts = []
    for m in q.get("messages") or []:
        parts = []
        for p in m.get("parts", []):
            if isinstance(p, str):
                parts.append(p)
            elif isinstance(p, dict) and "image" in p:
                parts.append(f"<image {p.get('image')}>")
        texts.append(f"[{m.get('role')}] " + "\n".join(parts))
    return texts


def _shown_once(q: dict[str, Any], shown: dict[str, str], here: str) -> dict[str, str]:
    """The prompt with each message in full the first time a cell shows it, and after that
    (a step or an episode that sends the same message again: the system message, the
    question of every step) a line saying where it was shown. The paper protocol's sweep sends
    some 5,000 queries made of a few hundred distinct messages."""
    lines = []
    for text in _message_texts(q):
        if text in shown:
            role = text[:text.index("]") + 1] if text.startswith("[") else ""
            lines.append(f"{role} (the same as in {shown[text]})")
        else:
            shown[text] = here
            lines.append(text)
    return {"prompt": "\n".join(lines)}


TEXT_LIMIT = 2500  # characters of a question or answer shown in the browser


def _clip(text: Any, limit: int = TEXT_LIMIT) -> str:
    text = "" if text is None else str(text)
    if len(text) <= limit:
        return text
    return text[:limit] + f"\n... ({len(text) - limit} more characters; full text in episodes.jsonl)"


def _slug(text: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in text)


def _copy_image(src: Path, dest: Path, max_width: int = 480) -> bool:
    """``src`` downscaled to ``dest`` (JPEG), once; False when ``src`` cannot be read."""
    if dest.exists() and src.exists() and dest.stat().st_mtime >= src.stat().st_mtime:
        return True
    try:
        from PIL import Image
        with Image.open(src) as im:
            im = im.convert("RGB")
            if im.width > max_width:
                im = im.resize((max_width, max(1, round(im.height * max_width / im.width))),
                               Image.BILINEAR)
            dest.parent.mkdir(parents=True, exist_ok=True)
            im.save(dest, "JPEG", quality=85)
        return True
    except OSError:
        return False


def trial_data(c: CellData, ep: dict[str, Any], assets: Path | None) -> dict[str, Any]:
    """One task-level trial for the browser, its images copied under ``assets``."""
    images, missing = [], []
    for role in ("reference", "observation"):
        raw = (ep.get("images") or {}).get(role)
        if not raw:
            continue
        src = Path(raw) if Path(raw).is_absolute() else c.path / raw
        name = f"trials/{_slug(c.key)}/{_slug(str(ep.get('trial')))}_{role}.jpg"
        if assets is not None and _copy_image(src, assets / name):
            images.append({"cam": role, "src": f"{ASSETS}/{name}"})
        else:
            missing.append(f"{role} image not found: {raw}")
    m = ep.get("metrics") or {}
    grading = ep.get("grading") or {}
    turns = []
    for i, t in enumerate(ep.get("turns") or []):
        cost = t.get("cost_usd")
        turns.append({
            "index": t.get("index", i), "kind": t.get("kind", "turn"),
            "question": _clip(t.get("text")), "answer": _clip(t.get("answer")),
            "images": [Path(str(x)).name for x in t.get("images") or []],
            "usage": f"{t.get('input_tokens', 0)} in / {t.get('output_tokens', 0)} out"
                     + (f", {t['latency_s']:.2f} s" if t.get("latency_s") is not None else "")
                     + (f", ${cost:.4f}" if cost is not None else "")
                     + (", cached" if t.get("cached") else ""),
            "parse_failure": t.get("parse_failure")})
    summary = ep.get("summary")
    extra = ep.get("extra") or {}
    judge = grading.get("judge") or {}
    jt = judge.get("turn") or {}
    return {
        "kind": "trial", "index": ep.get("trial"), "repeat": ep.get("repeat") or 0,
        "seed": ep.get("seed"),
        "structure_set": ep.get("structure_set"), "true_type": ep.get("failure_type"),
        "predicted": _predicted_type(ep), "metrics": m, "images": images, "missing": missing,
        "turns": turns, "summary": summary, "error": ep.get("error"),
        "right": ep.get("failure_type") == _predicted_type(ep),
        "grade": {"D": m.get("detection"), "A": m.get("analysis"), "P": m.get("planning"),
                  "A_closed": m.get("analysis_closed"), "P_minimal": m.get("planning_minimal"),
                  "P_verified": m.get("planning_verified"), "false_alarm": m.get("false_alarm"),
                  "R": m.get("recovered"), "R_verified": m.get("recovered_verified"),
                  "plan_reason": grading.get("plan_reason"),
                  "minimal_reason": grading.get("minimal_reason"),
                  "verified_plan_reason": grading.get("verified_plan_reason")},
        "analysis_text": _clip(ep.get("analysis_text")),
        "judge": {"name": judge.get("judge"), "correct": judge.get("correct"),
                  "explanation": judge.get("explanation"), "error": judge.get("error"),
                  "usage": (f"{jt.get('input_tokens', 0)} in / {jt.get('output_tokens', 0)} out"
                            + (", cached" if jt.get("cached") else "")) if jt else None}
        if judge else None,
        "initial_plan": ep.get("initial_plan"), "replans": ep.get("replans") or [],
        "extra": _clip(json.dumps(extra, indent=1, default=str), 1500) if extra else None,
        "executions": (grading.get("execution") or {}).get("executions") or [],
        "trial_folder": str(Path(str((ep.get("images") or {}).get("reference", ""))).parent)
        if (ep.get("images") or {}).get("reference") else None,
        "wall_s": ep.get("wall_s"), "gif": None}


def browser_data(root: Path, cells: list[CellData], assets: Path | None = None) -> list[dict[str, Any]]:
    out = []
    for c in cells:
        prefix = "" if c.path == root else f"{c.path.relative_to(root).as_posix()}/"
        episodes = []
        shown: dict[str, str] = {}  # a prompt text of this cell -> where it is shown in full
        for ep in c.episodes:
            if is_trial(ep):
                episodes.append(trial_data(c, ep, assets))
                continue
            steps = [{"step": 0, "action": "(start)", "images": [
                {"cam": k, "src": prefix + v} for k, v in sorted((ep.get("start_frames") or {}).items())],
                "metrics": ep.get("start_metrics", {}), "queries": [], "analysis": None,
                "events": [], "error": None}]
            for s in ep.get("steps", []):
                dec = s.get("decision") or {}
                info = dec.get("info") or {}
                steps.append({
                    "step": s.get("step"), "action": s.get("action"),
                    "images": [{"cam": k, "src": prefix + v} for k, v in sorted((s.get("frames") or {}).items())],
                    "metrics": s.get("metrics", {}), "analysis": info.get("analysis"),
                    "error": info.get("error"), "events": s.get("events", []) + (
                        [f"contact: {', '.join(s['contacts'])}"] if s.get("contacts") else []),
                    "queries": [{"name": q.get("name") or q.get("kind") or "query",
                                 **_shown_once(q, shown, f"episode {ep.get('episode')}, step "
                                                         f"{s.get('step')}"),
                                 "answer": q.get("answer"),
                                 "parsed": json.dumps(q.get("parsed"), indent=1) if q.get("parsed") else None,
                                 "tokens": f"{q.get('input_tokens', 0)} in / {q.get('output_tokens', 0)} out",
                                 "parse_failure": q.get("parse_failure")}
                                for q in s.get("queries") or []]})
            episodes.append({"kind": "episode", "index": ep.get("episode"), "seed": ep.get("seed"),
                             "metrics": ep.get("metrics", {}), "events": ep.get("events", []),
                             "n_steps": ep.get("n_steps"), "steps": steps, "gif": None,
                             "extra": {k: ep[k] for k in ("failure_type", "plan", "answer") if k in ep}})
        mode = None
        if any(e["kind"] == "trial" for e in episodes):
            from recovlm.eval.tables import cell_mode
            mode = cell_mode(c)
        out.append({"key": c.key, "label": c.label, "task": c.task, "summary": c.summary,
                    "mode": mode, "variation": c.variation,
                    "task_level": any(e["kind"] == "trial" for e in episodes),
                    "episodes": episodes})
    return out


# ------------------------------------------------------------------------------ assemble
def _table_html(t: Table) -> dict[str, Any]:
    clean = lambda s: html.escape(s.replace("**", ""))  # noqa: E731
    return {"title": t.title, "header": [clean(h) for h in t.header],
            "rows": [[clean(c) for c in r] for r in t.rows], "notes": [clean(n) for n in t.notes],
            "name": t.name, "markdown": t.markdown()}


def _env():
    from jinja2 import Environment, PackageLoader, select_autoescape

    # HTML is escaped; Markdown is not (an escape there shows as `&#39;` in every viewer)
    env = Environment(loader=PackageLoader("recovlm", "report"),
                      autoescape=select_autoescape(["html", "html.j2"], default=False),
                      trim_blocks=True, lstrip_blocks=True)
    env.filters["num"] = lambda v: "n/a" if v is None else (f"{v:.4g}" if isinstance(v, float) else v)
    return env


def write_gifs(root: Path, cells: list[CellData], browser: list[dict[str, Any]], assets: Path,
               gif_episodes: int | None = None, width: int = GIF_WIDTH, workers: int | None = None
               ) -> int:
    """An animated GIF per motion episode (the first ``gif_episodes`` of each cell when set),
    written by a thread pool (PIL and the GIF encoder release the GIL for much of the work)."""
    from concurrent.futures import ThreadPoolExecutor

    todo = []
    for c, b in zip(cells, browser):
        eps = [(ep, eb) for ep, eb in zip(c.episodes, b["episodes"]) if eb["kind"] == "episode"]
        if gif_episodes is not None and gif_episodes >= 0:
            eps = eps[:gif_episodes]
        for ep, eb in eps:
            name = f"{c.key if c.key != root.name else 'run'}_ep{ep.get('episode', 0):03d}.gif"
            todo.append((c.path, ep, eb, assets / name))
    workers = workers or min(8, (os.cpu_count() or 1) + 1)

    def one(item: tuple) -> None:
        cell_path, ep, eb, gif = item
        if episode_gif(cell_path, ep, gif, width):
            eb["gif"] = f"{ASSETS}/{gif.name}"

    with ThreadPoolExecutor(max_workers=workers) as pool:
        list(pool.map(one, todo))
    n_trials = write_trial_gifs(root, cells, browser, assets,
                                TRIAL_GIFS if gif_episodes is None else gif_episodes, width)
    return sum(1 for _, _, eb, _ in todo if eb["gif"]) + n_trials


#: executed-plan GIFs per task-level cell by default: each one runs the plan again in physics
#: with frames (1-4 s), so a 75-trial cell would add minutes; --gif-episodes N sets it
TRIAL_GIFS = 3


def write_trial_gifs(root: Path, cells: list[CellData], browser: list[dict[str, Any]],
                     assets: Path, limit: int, width: int = GIF_WIDTH) -> int:
    """A GIF of the first plan of each of the first ``limit`` (-1: all) trials of every
    task-level cell, executed again by the arm from the trial's failure state (in this
    process, one after the other: the scene's renderer is one GL context). Each GIF is kept
    in the trial's cache beside the execution's result, so a report built again (or another
    report of the same trials) copies it instead of running the plan in physics again."""
    n = 0
    for c, b in zip(cells, browser):
        trials = [eb for eb in b["episodes"] if eb["kind"] == "trial" and eb.get("executions")]
        for eb in trials if limit < 0 else trials[:limit]:
            meta = Path(eb["trial_folder"] or "") / "trial.json"
            if not meta.exists():
                continue
            name = f"{_slug(c.key)}_{_slug(str(eb['index']))}_exec.gif"
            _execution_gif(meta, eb["executions"][0]["plan"], assets / name, width)
            eb["gif"] = f"{ASSETS}/{name}"
            n += 1
    return n


def _execution_gif(meta: Path, plan: list[str], path: Path, width: int) -> None:
    """``path``: the GIF of ``plan`` executed on the trial of ``meta``, made by the task
    level's kind (from the trial's cache when a report made it before)."""
    from recovlm.eval.kinds import job_kind

    job_kind("task-level").execution_gif(meta, plan, path, width, GIF_FRAME_S)


# ------------------------------------------------------------------------------ one file
SINGLE_FILE = "report_single.html"
SINGLE_FRAME_WIDTH = 240  # pixels: the browser shows step images 120 px high
SINGLE_GIF_WIDTH = 160  # pixels per camera of an embedded GIF


def _data_uri(data: bytes, mime: str) -> str:
    import base64

    return f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}"


def _inside(root: Path, relative: Any) -> Path | None:
    """``root / relative`` when it is a file name inside ``root`` (symlinks resolved), else
    None: the single file embeds what the run folder holds, nothing a record points at
    elsewhere (``/home/me/.ssh/...``, ``../../``)."""
    try:
        base = Path(root).resolve()
        path = (base / str(relative)).resolve()
    except (OSError, ValueError, RuntimeError):
        return None
    return path if path.is_relative_to(base) else None


def _embedded_image(path: Path, max_width: int | None) -> str | None:
    """``path`` as a data URI: PNGs as they are (plots), other images as JPEG no wider than
    ``max_width``; None when it cannot be read."""
    import io

    from PIL import Image

    try:
        if path.suffix.lower() == ".png" and max_width is None:
            return _data_uri(path.read_bytes(), "image/png")
        with Image.open(path) as im:
            im = im.convert("RGB")
            if max_width and im.width > max_width:
                im = im.resize((max_width, max(1, round(im.height * max_width / im.width))),
                               Image.BILINEAR)
            buf = io.BytesIO()
            im.save(buf, "JPEG", quality=75)
        return _data_uri(buf.getvalue(), "image/jpeg")
    except OSError:
        return None


def _embed_images(root: Path, cells: list[CellData], ctx: dict[str, Any], gif_dir: Path,
                  gif_episodes: int | None) -> dict[str, Any]:
    """A copy of the report's context whose every image is inside it: plots and confusion
    matrices as PNG data URIs, step and trial images downscaled to JPEG, each GIF written
    again at :data:`SINGLE_GIF_WIDTH` and embedded (``gif_episodes`` caps them per cell)."""
    import copy

    def embed(items: list[dict[str, Any]], key: str, width: int | None) -> list[dict[str, Any]]:
        for item in items:  # a path out of the run folder (a record's "../..") is not read
            path = _inside(root, item[key])
            item[key] = _embedded_image(path, width) if path is not None else None
        return [item for item in items if item[key]]  # one that cannot be read is left out

    ctx = copy.deepcopy(ctx)
    gif_dir.mkdir(parents=True, exist_ok=True)
    ctx["plots"] = embed(ctx["plots"], "path", None)
    ctx["scores"] = embed(ctx.get("scores", []), "path", None)
    ctx["confusion"] = embed(ctx["confusion"], "path", None)
    n_gifs = 0
    for c, b in zip(cells, ctx["cells"]):
        gifs = 0
        for ep, eb in zip(c.episodes, b["episodes"]):
            eb["images"] = embed(eb.get("images", []), "src", SINGLE_FRAME_WIDTH)
            for step in eb.get("steps", []):
                step["images"] = embed(step["images"], "src", SINGLE_FRAME_WIDTH)
            if eb["kind"] != "episode":
                if eb.get("gif"):  # a trial's executed plan: the GIF written for the folder
                    g = _inside(root, eb["gif"])
                    eb["gif"] = (_data_uri(g.read_bytes(), "image/gif")
                                 if g is not None and g.is_file() else None)
                continue
            eb["gif"] = None
            if gif_episodes is not None and 0 <= gif_episodes <= gifs:
                continue
            gif = gif_dir / f"{_slug(c.key)}_ep{ep.get('episode', 0):03d}.gif"
            if episode_gif(c.path, ep, gif, SINGLE_GIF_WIDTH):
                eb["gif"] = _data_uri(gif.read_bytes(), "image/gif")
                gifs += 1
        n_gifs += gifs
    ctx["single_file"], ctx["n_gifs"] = True, n_gifs
    return ctx


def write_report(root: Path, gif_episodes: int | None = None, gif_width: int = GIF_WIDTH,
                 single_file: bool = False) -> tuple[Path, Path]:
    """Write ``report.html`` and ``report.md`` into ``root``; ``gif_episodes``: GIFs per cell
    (None or a negative number: every episode). ``single_file``: also write
    ``report_single.html``, which holds its images (downscaled) and so opens alone, and
    return it in place of ``report.html``."""
    root = Path(root)
    if not root.is_dir():
        raise ReportError(f"{root} is not a folder")
    cells = load_cells(root)
    if not cells:
        raise ReportError(f"{root} holds no results (no summary.json in it or its sub-folders); "
                          "run `recovlm bench CONFIG --out DIR` first")
    assets = root / ASSETS
    assets.mkdir(exist_ok=True)
    tables = write_tables(root) if (root / "bench.json").exists() else all_tables(root)
    plots = metric_plots(cells, assets)
    scores = score_plots(cells, assets)
    confusion = confusion_plots(cells, assets)
    browser = browser_data(root, cells, assets)
    n_gifs = write_gifs(root, cells, browser, assets, gif_episodes, gif_width)
    n_motion = sum(1 for b in browser for e in b["episodes"] if e["kind"] == "episode")
    bench = json.loads((root / "bench.json").read_text()) if (root / "bench.json").exists() else {}
    skipped = [(c["key"], c["skip"]) for c in bench.get("cells", []) if c.get("skip")]
    ctx = {"title": f"recovlm report: {bench.get('config', {}).get('name') or root.name}",
           "root": root.name, "tables": [_table_html(t) for t in tables], "plots": plots, "scores": scores,
           "confusion": confusion, "cells": browser, "skipped": skipped,
           "description": bench.get("config", {}).get("description", ""),
           "n_gifs": n_gifs, "n_motion": n_motion, "single_file": False, "gif_cap": gif_episodes
           if gif_episodes is not None and gif_episodes >= 0 else None}
    env = _env()
    html_path, md_path = root / "report.html", root / "report.md"
    html_path.write_text(env.get_template("report.html.j2").render(**ctx), encoding="utf-8")
    md_path.write_text(env.get_template("report.md.j2").render(**ctx), encoding="utf-8")
    if single_file:
        one = _embed_images(root, cells, ctx, assets / "single", gif_episodes)
        html_path = root / SINGLE_FILE
        html_path.write_text(env.get_template("report.html.j2").render(**one), encoding="utf-8")
    return html_path, md_path
