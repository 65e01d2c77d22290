"""What the report shows of each record: the failures-first gallery and the cell pages.

Every cell's records are put worst first (:func:`failures_first`: by the task's headline
metric, a trial by its grades), so a reader sees what went wrong before what went right.
A motion episode becomes an entry with each step's frames (links into the cell's folder,
loaded when the step is opened), its action, the model's answers and each prompt message in
full the first time the cell sends it; a task-level trial one with its two images (copied,
downscaled, from the trial cache), every turn, the structured summary and the grades.

GIFs are made from the frames the run saved, never by running the physics again: an
episode's GIF for the gallery (the worst :data:`GALLERY_PER_CELL` of each cell by default),
each frame captioned with the episode, the step, the action and the model's answer; a
trial's executed plan from the trial cache, where the task level keeps it.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from recovlm.eval.records import EpisodeRecord, ModelCall, Record, StepRecord, TrialRecord
from recovlm.eval.tables import CellData

ASSETS = "report_assets"
GIF_WIDTH = 200  # pixels per camera (a gallery card shows it 250 px wide; the cell page has the full frames)
GIF_FRAME_S = 0.4  # seconds per frame
CAPTION_PX = 14  # the strip under each frame with its caption
#: gallery entries (the worst records) per cell, each with its GIF
GALLERY_PER_CELL = 2
#: executed-plan GIFs per task-level cell: each is made once, in physics, and kept in the
#: trial cache, so a report built again copies it
TRIAL_GIFS = 3
TEXT_LIMIT = 2500  # characters of a question or answer shown in the browser


# ------------------------------------------------------------------------------ order
def _headline(task: str) -> tuple[str, bool] | None:
    """A motion task's headline metric and whether higher is better, as the task declares
    (:meth:`~recovlm.tasks.base.MotionTask.headline`); None for other tasks."""
    from recovlm.eval.kinds import kind_of_task

    if kind_of_task(task) != "motion":
        return None
    try:
        from recovlm.tasks.registry import get_task_class

        return get_task_class(task).headline()
    except Exception:  # a task this checkout lacks: no order but the log's
        return None


def outcome(task: str, record: Record) -> float:
    """How well a record went, higher is better: a motion episode's headline metric (negated
    where lower is better), a trial's share of its grades passed (a success trial: no false
    alarm), any other record's share of its rate metrics."""
    m = record.metrics
    if isinstance(record, TrialRecord):
        if record.true_type == "none":
            return 1.0 - float(m.get("false_alarm") or 0.0)
        grades = [float(m[k]) for k in ("detection", "analysis", "planning", "recovered")
                  if isinstance(m.get(k), (int, float))]
        return sum(grades) / len(grades) if grades else 0.0
    head = _headline(task)
    if head is not None and isinstance(m.get(head[0]), (int, float)):
        return float(m[head[0]]) if head[1] else -float(m[head[0]])
    rates = [float(v) for k, v in m.items() if k in ("completed", "detection", "recovered")
             and isinstance(v, (int, float))]
    return sum(rates) / len(rates) if rates else 0.0


def failures_first(c: CellData) -> list[Record]:
    """The cell's records, worst first (ties in the log's order)."""
    return sorted(c.records, key=lambda r: outcome(c.task, r))


def outcome_text(task: str, record: Record) -> str:
    """The record's outcome in a few words, for a gallery caption."""
    m = record.metrics
    if isinstance(record, TrialRecord):
        parts = [f"{k} {int(m[k])}" for k in ("detection", "analysis", "planning", "recovered")
                 if isinstance(m.get(k), (int, float))]
        return f"true {record.true_type}, named {record.predicted_type}: " + " ".join(parts)
    head = _headline(task)
    if head is not None and head[0] in m:
        return f"{head[0]} {_num(m[head[0]])}"
    return ", ".join(f"{k} {_num(v)}" for k, v in list(m.items())[:3])


def _num(v: Any) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


# ------------------------------------------------------------------------------ GIFs
def short_answer(q: ModelCall) -> str:
    """A call's answer in a few words: its parsed fields' values, else its text's first line."""
    if isinstance(q.parsed, dict):
        values = [str(v) for v in q.parsed.values() if isinstance(v, (str, int, float, bool))]
        if values:
            return ", ".join(values)
    lines = (q.answer or "").strip().splitlines()
    return lines[0] if lines else ""


def step_caption(ep: EpisodeRecord, s: StepRecord) -> str:
    """``episode 3 · step 5: up · the answer``: what a frame shows the policy decided."""
    answered = [q for q in s.queries if q.answer]
    decided = [q for q in answered if isinstance(q.parsed, dict)]  # the decision's
    answer = short_answer((decided or answered)[0]) if answered else ""
    caption = f"episode {ep.episode} · step {s.step}: {s.action or '-'}"
    return caption + (f" · {answer}" if answer else "")


def _frame_lists(ep: EpisodeRecord) -> list[tuple[dict[str, str], str]]:
    """Each frame set of an episode (camera -> file) with its caption."""
    out = [(ep.start_frames, f"episode {ep.episode} · start")]
    out += [(s.frames, step_caption(ep, s)) for s in ep.steps]
    return [(f, c) for f, c in out if f]


def captioned(image: np.ndarray, caption: str) -> np.ndarray:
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


def episode_gif(cell_dir: Path, ep: EpisodeRecord, path: Path, width: int = GIF_WIDTH,
                frame_s: float = GIF_FRAME_S) -> bool:
    """An animated GIF of the episode's saved frames (cameras side by side, downscaled), each
    frame captioned with its step, the action taken and the model's answer."""
    from PIL import Image

    images = []
    for frames, caption in _frame_lists(ep):
        row = []
        for cam in sorted(frames):
            f = cell_dir / frames[cam]
            if not f.exists():
                continue
            with Image.open(f) as im:
                im = im.convert("RGB")
                h = max(1, round(im.height * width / im.width))
                row.append(np.asarray(im.resize((width, h), Image.BILINEAR)))
        if row:
            hmin = min(r.shape[0] for r in row)
            images.append(captioned(np.concatenate([r[:hmin] for r in row], axis=1), caption))
    if not images:
        return False
    shape = images[0].shape
    from recovlm.sim.render import write_gif

    write_gif(path, [im for im in images if im.shape == shape], frame_s)
    return True


# ------------------------------------------------------------------------------ entries
def _message_texts(q: ModelCall) -> list[str]:
    """Each message of a query as text (its role, its parts; an image as its camera)."""
    texts = []
    for m in q.messages:
        parts = []
        for p in m.get("parts", []):
            if isinstance(p, str):
                parts.append(p)
            elif isinstance(p, dict) and "image" in p:
                parts.append(f"<image {p.get('image')}>")
        texts.append(f"[{m.get('role')}] " + "\n".join(parts))
    return texts


def shown_once(q: ModelCall, shown: dict[str, str], here: str) -> dict[str, str]:
    """The messages of a query its cell has not shown yet, in full (``prompt``), and where
    the first of the others was shown (``prompt_ref``): the system message and the question
    of every step are sent again and again (the paper protocol's sweep sends some 11,000
    queries made of a few hundred distinct messages), and a continuing query's assistant
    message is the answer shown just before. The answer is remembered too, so the next
    query's copy of it is not shown again."""
    lines, refs = [], []
    for text in _message_texts(q):
        if text in shown:
            refs.append(shown[text])
        else:
            shown[text] = here
            lines.append(text)
    if q.answer:
        shown.setdefault(f"[assistant] {q.answer}", f"{here} (its answer)")
    ref = ""
    if refs:
        ref = f"{len(refs)} message{'s' if len(refs) > 1 else ''} as in {refs[0]}"
    return {"prompt": "\n".join(lines), "prompt_ref": ref}


def clip(text: Any, limit: int = TEXT_LIMIT) -> str:
    text = "" if text is None else str(text)
    if len(text) <= limit:
        return text
    return text[:limit] + f"\n... ({len(text) - limit} more characters; full text in episodes.jsonl)"


def slug(text: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in text)


def _parsed_text(q: ModelCall) -> str | None:
    """The parsed answer, when it says more than the answer's own text (a JSON answer parses
    to itself: shown once)."""
    if not q.parsed:
        return None
    try:
        if json.loads(q.answer or "null") == q.parsed:
            return None
    except ValueError:
        pass
    return json.dumps(q.parsed, indent=1)


def _usage(q: ModelCall) -> str:
    """``1200 in / 40 out, 0.81 s, $0.0031, cached``, leaving out what is zero or unknown."""
    parts = [f"{q.input_tokens} in / {q.output_tokens} out"] if q.input_tokens or q.output_tokens else []
    parts += [f"{q.latency_s:.2f} s"] if q.latency_s is not None else []
    parts += [f"${q.cost_usd:.4f}"] if q.cost_usd else []
    return ", ".join(parts + (["cached"] if q.cached else []))


def _step_entry(ep: EpisodeRecord, s: StepRecord, frames: str, shown: dict[str, str]
                ) -> dict[str, Any]:
    here = f"episode {ep.episode}, step {s.step}"
    return {
        "step": s.step, "action": s.action, "metrics": s.metrics,
        "images": [{"cam": k, "src": frames + v} for k, v in sorted(s.frames.items())],
        "analysis": s.info.get("analysis"), "error": s.info.get("error"),
        "events": s.events + ([f"contact: {', '.join(s.contacts)}"] if s.contacts else []),
        "queries": [{"name": q.label, **shown_once(q, shown, here), "answer": clip(q.answer),
                     "parsed": _parsed_text(q), "tokens": _usage(q),
                     "parse_failure": q.parse_failure} for q in s.queries]}


def episode_entry(ep: EpisodeRecord, frames: str, shown: dict[str, str]) -> dict[str, Any]:
    """One motion episode for a cell page; ``frames``: the path from the page to the cell."""
    start = {"step": 0, "action": "(start)", "metrics": ep.start_metrics, "queries": [],
             "images": [{"cam": k, "src": frames + v} for k, v in sorted(ep.start_frames.items())],
             "analysis": None, "events": [], "error": None}
    return {"kind": "episode", "index": ep.episode, "anchor": f"ep{ep.episode}",
            "seed": ep.seed, "metrics": ep.metrics, "events": ep.events,
            "n_steps": ep.n_steps, "gif": None,
            "steps": [start, *(_step_entry(ep, s, frames, shown) for s in ep.steps)]}


def copy_image(src: Path, dest: Path, max_width: int = 240) -> bool:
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


def _trial_images(c: CellData, ep: TrialRecord, assets: Path | None
                  ) -> tuple[list[dict[str, str]], list[str]]:
    images, missing = [], []
    for role in ("reference", "observation"):
        raw = getattr(ep.images, role)
        if not raw:
            continue
        src = Path(raw) if Path(raw).is_absolute() else c.path / raw
        name = f"trials/{slug(c.key)}/{slug(ep.trial)}_{role}.jpg"
        if assets is not None and copy_image(src, assets / name):
            images.append({"cam": role, "src": f"{ASSETS}/{name}", "full": src.as_uri()
                           if src.is_absolute() else None})
        else:
            missing.append(f"{role} image not found: {raw}")
    return images, missing


def trial_entry(c: CellData, ep: TrialRecord, assets: Path | None) -> dict[str, Any]:
    """One task-level trial for a cell page, its images copied under ``assets``."""
    images, missing = _trial_images(c, ep, assets)
    m, g = ep.metrics, ep.grading
    judge = g.judge
    return {
        "kind": "trial", "index": ep.trial, "anchor": slug(f"{ep.trial}-{ep.repeat}"),
        "repeat": ep.repeat, "seed": ep.seed, "structure_set": ep.structure_set,
        "true_type": ep.true_type, "predicted": ep.predicted_type, "metrics": m,
        "images": images, "missing": missing, "summary": ep.summary, "error": ep.error,
        "right": ep.true_type == ep.predicted_type,
        "turns": [{"index": (t.model_extra or {}).get("index", i), "kind": t.kind or "turn", "question": clip(t.text), "answer": clip(t.answer),
                   "images": [Path(str(x)).name for x in t.images], "usage": _usage(t),
                   "parse_failure": t.parse_failure} for i, t in enumerate(ep.turns)],
        "grade": {"D": m.get("detection"), "A": m.get("analysis"), "P": m.get("planning"),
                  "A_closed": m.get("analysis_closed"), "P_minimal": m.get("planning_minimal"),
                  "P_verified": m.get("planning_verified"), "false_alarm": m.get("false_alarm"),
                  "R": m.get("recovered"), "R_verified": m.get("recovered_verified"),
                  "plan_reason": g.plan_reason, "minimal_reason": g.minimal_reason,
                  "verified_plan_reason": g.verified_plan_reason},
        "analysis_text": clip(ep.analysis_text),
        "judge": {"name": judge.judge, "correct": judge.correct,
                  "explanation": judge.explanation, "error": judge.error,
                  "usage": _usage(judge.turn) if judge.turn else None} if judge else None,
        "initial_plan": ep.initial_plan, "replans": ep.replans,
        "extra": clip(json.dumps(ep.extra, indent=1, default=str), 1500) if ep.extra else None,
        "executions": g.executions,
        "trial_folder": str(Path(ep.images.reference).parent) if ep.images.reference else None,
        "wall_s": ep.wall_s, "gif": None}


def other_entry(ep: Record) -> dict[str, Any]:
    """A record of a kind the report has no page layout for: its key and metrics."""
    return {"kind": "other", "index": str(ep.key), "anchor": slug(f"r{ep.key}"),
            "metrics": ep.metrics, "gif": None}


def cell_entries(root: Path, c: CellData, assets: Path | None) -> list[dict[str, Any]]:
    """The cell's records as page entries, worst first; every picture's path is relative to
    ``root`` (a page elsewhere puts its way to ``root`` before it)."""
    frames = "" if c.path == root else f"{c.path.relative_to(root).as_posix()}/"
    shown: dict[str, str] = {}  # a prompt text of this cell -> where it is shown in full
    out = []
    ordered = failures_first(c)
    best = outcome(c.task, ordered[-1]) if ordered else 0.0
    for r in ordered:
        if isinstance(r, EpisodeRecord):
            out.append(episode_entry(r, frames, shown))
        elif isinstance(r, TrialRecord):
            out.append(trial_entry(c, r, assets))
        else:
            out.append(other_entry(r))
        out[-1]["outcome"] = outcome_text(c.task, r)
        out[-1]["worse"] = outcome(c.task, r) < best  # than the cell's best
    return out


# ------------------------------------------------------------------------------ gallery
def write_gallery_gifs(cells: list[CellData], pages: list[dict[str, Any]], assets: Path,
                       per_cell: int = GALLERY_PER_CELL, width: int = GIF_WIDTH,
                       workers: int | None = None) -> int:
    """A GIF of each of the first ``per_cell`` (-1: every) motion episodes of each cell's
    page (its worst), from the frames the run saved, by a thread pool (PIL and the GIF
    encoder release the GIL for much of the work). Returns how many were written."""
    from concurrent.futures import ThreadPoolExecutor

    todo = []
    for c, page in zip(cells, pages):
        by_index = {r.episode: r for r in c.records if isinstance(r, EpisodeRecord)}
        entries = [e for e in page["entries"] if e["kind"] == "episode"]
        for e in entries if per_cell < 0 else entries[:per_cell]:
            name = f"{slug(page['key'])}_ep{e['index']:03d}.gif"
            todo.append((c.path, by_index[e["index"]], e, assets / name))

    def one(item: tuple) -> None:
        cell_path, ep, entry, gif = item
        if episode_gif(cell_path, ep, gif, width):
            entry["gif"] = f"{ASSETS}/{gif.name}"

    with ThreadPoolExecutor(max_workers=workers or min(8, (os.cpu_count() or 1) + 1)) as pool:
        list(pool.map(one, todo))
    return sum(1 for *_, e, _ in todo if e["gif"])


def write_trial_gifs(pages: list[dict[str, Any]], assets: Path, limit: int = TRIAL_GIFS,
                     width: int = GIF_WIDTH,
                     make: Callable[[Path, list[str], Path, int, float], None] | None = None
                     ) -> int:
    """The GIF of the first plan of each of the first ``limit`` (-1: all) trials of every
    task-level page (its worst first), as the task level keeps it in the trial's cache
    (made there the first time a report asks, one after the other in this process: the
    scene's renderer is one GL context)."""
    if make is None:
        from recovlm.eval.kinds import job_kind

        make = job_kind("task-level").execution_gif
    n = 0
    for page in pages:
        trials = [e for e in page["entries"] if e["kind"] == "trial" and e.get("executions")]
        for e in trials if limit < 0 else trials[:limit]:
            meta = Path(e["trial_folder"] or "") / "trial.json"
            if not meta.exists():
                continue
            name = f"{slug(page['key'])}_{slug(str(e['index']))}_exec.gif"
            make(meta, e["executions"][0]["plan"], assets / name, width, GIF_FRAME_S)
            e["gif"] = f"{ASSETS}/{name}"
            n += 1
    return n


def gallery(pages: list[dict[str, Any]], per_cell: int = GALLERY_PER_CELL,
            in_page: bool = False) -> list[dict[str, Any]]:
    """Failures first: each cell's worst ``per_cell`` entries (-1: its worst 12) as cards
    with their GIF or image, outcome and a link to the entry on the cell's page
    (``in_page``: further down the same page, as the single file holds every cell); the
    cells whose worst is worse than their best come first."""
    cards = []
    for order, page in enumerate(pages):
        href = f"#{page['slug']}" if in_page else page["href"]
        for e in page["entries"][:12 if per_cell < 0 else per_cell]:
            picture = e.get("gif") or next((im["src"] for im in e.get("images", [])
                                            if im["cam"] == "observation"), None)
            cards.append({"cell": page["key"], "cell_href": href, "worse": e["worse"],
                          "title": (f"episode {e['index']}" if e["kind"] == "episode"
                                    else f"trial {e['index']}"), "outcome": e["outcome"],
                          "picture": picture, "order": order,
                          "href": (f"{href}-{e['anchor']}" if in_page
                                   else f"{href}#{e['anchor']}")})
    failing = {c["cell"] for c in cards if c["worse"]}
    return sorted(cards, key=lambda c: (c["cell"] not in failing, c["order"]))
