"""``recovlm report DIR``: a report of a sweep (or a single run folder) to read and to send.

``DIR/report.html`` is the overview: the tables, the scores of each Table I column with their
95% intervals beside the paper's, each metric against the step, the failure-type confusion
matrices, a failures-first gallery (each cell's worst episodes and trials, with captioned
GIFs) and a link per cell to its page. ``DIR/report_cells/<cell>.html`` is a cell's browser,
worst first: per motion episode each step's frames (the run's own files, loaded when the
step is opened), the action, the model's answers and each prompt message in full once; per
task-level trial its images, every turn, the structured summary and the grades
(:mod:`.report_browser`). ``DIR/report.md`` says the same in Markdown.

The report is a folder: every picture is a relative link inside DIR (task-level trial
images are copied, downscaled, into ``DIR/report_assets/`` since the records point into the
trial cache). ``--single-file`` also writes ``report_single.html``, one page with every
cell's browser and its pictures embedded (downscaled; of each episode its last frames), which
opens alone. GIFs come from the frames the run saved, never from running the physics again;
only a trial's executed plan is drawn by the task level once and kept in the trial cache.
Templates are package data in ``recovlm/report/``.
"""

from __future__ import annotations

import html
import json
import os
import shutil
from pathlib import Path
from typing import Any

from recovlm.eval.report_browser import (ASSETS, GALLERY_PER_CELL, GIF_WIDTH, TRIAL_GIFS,
                                         cell_entries, episode_gif, gallery, slug,
                                         write_gallery_gifs, write_trial_gifs)
from recovlm.eval.report_plots import confusion_plots, metric_plots, score_plots
from recovlm.eval.tables import CellData, Table, all_tables, cell_mode, load_cells, write_tables

CELL_PAGES = "report_cells"
SINGLE_FILE = "report_single.html"
SINGLE_FRAME_WIDTH = 200  # pixels: the browser shows step images 120 px high
SINGLE_GIF_WIDTH = 160  # pixels per camera of an embedded GIF


class ReportError(RuntimeError):
    """The folder holds nothing to report on."""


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
    env.filters["text"] = _text
    return env


def compact(page: str) -> str:
    """``page`` without the indentation of its lines, except inside ``<pre>`` (a tenth of a
    cell page's bytes)."""
    import re

    parts = re.split(r"(<pre>.*?</pre>)", page, flags=re.S)
    return "".join(p if p.startswith("<pre>") else re.sub(r"\n[ \t]+", "\n", p) for p in parts)


def _text(value: Any) -> Any:
    """Text in an element (a prompt, an answer) escaped as text needs: ``&``, ``<`` and
    ``>``; quotes stay as they are (an answer full of JSON is a fifth shorter)."""
    from markupsafe import Markup

    return Markup(html.escape("" if value is None else str(value), quote=False))


def cell_pages(root: Path, cells: list[CellData], assets: Path) -> list[dict[str, Any]]:
    """Each cell's page: its identity, summary and entries (worst first)."""
    pages = []
    for c in cells:
        name = "run" if c.path == root else slug(c.key)
        pages.append({"key": c.key, "slug": slug(c.key), "label": c.label, "task": c.task, "summary": c.summary,
                      "mode": cell_mode(c) if c.trials else None, "variation": c.variation,
                      "task_level": bool(c.trials), "href": f"{CELL_PAGES}/{name}.html",
                      "entries": cell_entries(root, c, assets)})
    return pages


def _clear_old_output(root: Path, assets: Path) -> None:
    """The GIFs and cell pages of an earlier report go: a report shows this run's records."""
    for gif in assets.glob("*.gif"):
        gif.unlink()
    shutil.rmtree(root / CELL_PAGES, ignore_errors=True)
    shutil.rmtree(assets / "single", ignore_errors=True)


def _context(root: Path, cells: list[CellData], gif_episodes: int | None, gif_width: int,
             leaderboard: Path | None = None) -> dict[str, Any]:
    assets = root / ASSETS
    assets.mkdir(exist_ok=True)
    _clear_old_output(root, assets)
    tables = write_tables(root) if (root / "bench.json").exists() else all_tables(root)
    pages = cell_pages(root, cells, assets)
    per_cell = GALLERY_PER_CELL if gif_episodes is None else gif_episodes
    n_gifs = write_gallery_gifs(cells, pages, assets, per_cell, gif_width)
    n_gifs += write_trial_gifs(pages, assets, TRIAL_GIFS if gif_episodes is None
                               else gif_episodes, gif_width)
    bench = json.loads((root / "bench.json").read_text()) if (root / "bench.json").exists() else {}
    leaderboard = leaderboard or root / "leaderboard" / "leaderboard.html"
    return {"title": f"recovlm report: {bench.get('config', {}).get('name') or root.name}",
            "root": root.name, "tables": [_table_html(t) for t in tables],
            "plots": metric_plots(cells, assets), "scores": score_plots(cells, assets),
            "confusion": confusion_plots(cells, assets), "cells": pages,
            "gallery": gallery(pages, per_cell),
            "skipped": [(c["key"], c["skip"]) for c in bench.get("cells", []) if c.get("skip")],
            "description": bench.get("config", {}).get("description", ""),
            "leaderboard": Path(os.path.relpath(leaderboard, root)).as_posix()
            if leaderboard.is_file() else None,
            "n_gifs": n_gifs, "per_cell": per_cell, "single_file": False, "base": "",
            "n_motion": sum(1 for p in pages for e in p["entries"] if e["kind"] == "episode")}


# ------------------------------------------------------------------------------ one file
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
            im.save(buf, "JPEG", quality=70)
        return _data_uri(buf.getvalue(), "image/jpeg")
    except OSError:
        return None


def _embedder(root: Path):
    """``embed(items, key, width)``: each item's picture at ``key`` as a data URI (a path out
    of the run folder, a record's ``../..``, is not read; one that cannot be read is left
    out); GIFs as they are."""
    def embed(items: list[dict[str, Any]], key: str, width: int | None) -> list[dict[str, Any]]:
        for item in items:
            path = _inside(root, item[key]) if item.get(key) else None
            if path is not None and path.suffix.lower() == ".gif":
                item[key] = _data_uri(path.read_bytes(), "image/gif") if path.is_file() else None
            else:
                item[key] = _embedded_image(path, width) if path is not None else None
            item.pop("full", None)  # a link to the trial cache: not in a file sent alone
        return [item for item in items if item[key]]
    return embed


def _embed_images(root: Path, cells: list[CellData], ctx: dict[str, Any],
                  gif_dir: Path) -> dict[str, Any]:
    """A copy of the report's context with every cell's browser inline and every picture in
    it: plots as PNG, trial images and each episode's last frames as small JPEGs (the other
    steps' frames stay in the folder's report), the gallery's GIFs written again at
    :data:`SINGLE_GIF_WIDTH`."""
    import copy

    embed = _embedder(root)
    ctx = copy.deepcopy(ctx)
    gif_dir.mkdir(parents=True, exist_ok=True)
    for key in ("plots", "scores", "confusion"):
        ctx[key] = embed(ctx[key], "path", None)
    for c, page in zip(cells, ctx["cells"]):
        by_index = {getattr(r, "episode", None): r for r in c.records}
        for e in page["entries"]:
            e["images"] = embed(e.get("images", []), "src", SINGLE_FRAME_WIDTH)
            steps = e.get("steps", [])
            for i, step in enumerate(steps):
                step["images"] = (embed(step["images"], "src", SINGLE_FRAME_WIDTH)
                                  if i == len(steps) - 1 else [])
            if e["kind"] == "episode" and e.get("gif"):
                gif = gif_dir / f"{slug(c.key)}_ep{e['index']:03d}.gif"
                made = episode_gif(c.path, by_index[e["index"]], gif, SINGLE_GIF_WIDTH)
                e["gif"] = gif.relative_to(root).as_posix() if made else None
            e["gif"] = (embed([{"gif": e["gif"]}], "gif", None) or [{"gif": None}])[0]["gif"] \
                if e.get("gif") else None
    ctx["gallery"] = gallery(ctx["cells"], ctx["per_cell"], in_page=True)
    shown = {card["href"] for card in ctx["gallery"]}
    for page in ctx["cells"]:  # a GIF in a gallery card is not embedded a second time
        for e in page["entries"]:
            if f"#{page['slug']}-{e['anchor']}" in shown and e.get("gif"):
                e["gif"], e["gif_in_gallery"] = None, True
    ctx["single_file"] = True
    return ctx


def write_report(root: Path, gif_episodes: int | None = None, gif_width: int = GIF_WIDTH,
                 single_file: bool = False, leaderboard: Path | None = None
                 ) -> tuple[Path, Path]:
    """Write ``report.html``, ``report.md`` and a page per cell into ``root``.
    ``gif_episodes``: gallery entries per cell, each with its GIF (default
    :data:`~.report_browser.GALLERY_PER_CELL`; a negative number: a GIF of every episode).
    ``single_file``: also write ``report_single.html``, which holds its images (downscaled)
    and so opens alone, and return it in place of ``report.html``. ``leaderboard``: the
    ``leaderboard.html`` of ``recovlm compare`` to link (default: ``root/leaderboard/``'s)."""
    root = Path(root)
    if not root.is_dir():
        raise ReportError(f"{root} is not a folder")
    cells = load_cells(root)
    if not cells:
        raise ReportError(f"{root} holds no results (no summary.json in it or its sub-folders); "
                          "run `recovlm bench CONFIG --out DIR` first")
    ctx = _context(root, cells, gif_episodes, gif_width, leaderboard)
    env = _env()
    html_path, md_path = root / "report.html", root / "report.md"
    html_path.write_text(compact(env.get_template("report.html.j2").render(**ctx)),
                         encoding="utf-8")
    md_path.write_text(env.get_template("report.md.j2").render(**ctx), encoding="utf-8")
    page = env.get_template("cell.html.j2")
    (root / CELL_PAGES).mkdir(exist_ok=True)
    for cell in ctx["cells"]:
        (root / cell["href"]).write_text(compact(page.render(**{**ctx, "base": "../"},
                                                             cell=cell)), encoding="utf-8")
    if single_file:
        one = _embed_images(root, cells, ctx, root / ASSETS / "single")
        html_path = root / SINGLE_FILE
        html_path.write_text(compact(env.get_template("report.html.j2").render(**one)),
                             encoding="utf-8")
        shutil.rmtree(root / ASSETS / "single", ignore_errors=True)  # inside the file now
    return html_path, md_path
