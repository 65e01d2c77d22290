"""``recovlm prompts``: write exactly what a strategy would send for the first step, offline.

For ``recovlm run TASK --seed N`` the first episode uses seed ``episode_seeds(N, 1)[0]``; the
dry run renders that same scene, so its images are the run's first frames. Per query it
writes ``qNN_<name>.txt`` (the texts, readable), ``qNN_<name>.json`` (the messages with image
file names, and the JSON schema of the answer) and the images exactly as they are attached
(after overlays, before the backend's resize/encoding). Correction queries that quote the
Failure Detector's answer contain a placeholder for it, and say so.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import imageio.v3 as iio

from recovlm.prompting.builder import PromptBuilder, visual_elements_for
from recovlm.prompting.strategy import Strategy, get_strategy
from recovlm.prompting.templates import ANALYSIS_PLACEHOLDER
from recovlm.vlm.base import ImagePart

PLACEHOLDER_NOTE = ("NOTE: this query depends on the answer of the Failure Detector query "
                    "({detector}); its analysis is not known without calling a model, so the "
                    "text holds the placeholder\n  " + ANALYSIS_PLACEHOLDER + "\nwhere the "
                    "detector's free-text answer goes at run time.")


def _slug(name: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in name).strip("_")


def _write_query(q: Any, number: int, header: list[str], out: Path, detector: str
                 ) -> tuple[dict[str, Any], list[Path]]:
    """One query as ``qNN_name.txt`` (what a person reads), ``.json`` (what a program reads)
    and its images; its entry in ``index.json`` and the files written."""
    stem = f"q{number:02d}_{_slug(q.name)}"
    lines = list(header)
    if q.continues:
        lines += [f"# continues the conversation of {q.continues}: its messages, its "
                  "answer as the assistant turn, then this question (no new image)"]
    if q.uses_analysis:
        lines += ["", PLACEHOLDER_NOTE.format(detector=q.continues or detector)]
    written: list[Path] = []
    messages = []
    for m in q.messages:
        lines += ["", f"===== {m.role} ====="]
        parts: list[Any] = []
        for p in m.parts:
            if isinstance(p, ImagePart):
                path = out / f"{stem}_image{len(written) + 1}_{_slug(p.label)}.png"
                iio.imwrite(path, p.image)
                written.append(path)
                lines.append(f"[image: {path.name} ({p.label})]")
                parts.append({"image": path.name, "label": p.label})
            else:
                lines.append(p)
                parts.append(p)
        messages.append({"role": m.role, "parts": parts})
    images = len(written)
    txt, js = out / f"{stem}.txt", out / f"{stem}.json"
    txt.write_text("\n".join(lines) + "\n")
    body = {"name": q.name, "kind": q.kind, "axis": q.axis.name if q.axis else None,
            "templates": q.templates, "messages": messages,
            "schema": q.schema.model_json_schema() if q.schema else None,
            "depends_on_detector": q.uses_analysis,
            "analysis_placeholder": ANALYSIS_PLACEHOLDER if q.uses_analysis else None}
    js.write_text(json.dumps(body, indent=2) + "\n")
    entry = {"query": number, "name": q.name, "kind": q.kind, "text": txt.name,
             "json": js.name, "images": images, "new_images": 0 if q.continues else images,
             "continues": q.continues, "depends_on_detector": q.uses_analysis}
    return entry, [*written, txt, js]


def write_dry_run(task_id: str, strategy: "str | Strategy", seed: int, out: str | Path,
                  prompt_dir: str | None = None, variation: str = "clean") -> list[Path]:
    """What the first step of ``task_id`` under ``strategy`` would send, written to ``out``
    (each query's text, JSON and images, then ``index.json``), so a prompt can be read
    before any model is paid for; returns the files written."""
    from recovlm.seeding import episode_seeds
    from recovlm.tasks.registry import make_task

    spec = get_strategy(strategy)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    elements = visual_elements_for(spec, task_id)
    task = make_task(task_id, key_visual_elements=elements, variation=variation)
    task.set_element_style(spec.element_style)
    written: list[Path] = []
    try:
        ep_seed = episode_seeds(seed, 1)[0]
        obs = task.reset(ep_seed)
        queries = PromptBuilder(task, spec, prompt_dir).plan(obs)
        detector = next((f"q{i:02d}_{_slug(q.name)}" for i, q in enumerate(queries, 1)
                         if q.kind == "detector"), "")
        index: list[dict[str, Any]] = []
        for i, q in enumerate(queries, 1):
            header = [f"# query {i} of {len(queries)}: {q.name} ({q.kind})",
                      f"# strategy {spec.name}: {json.dumps(spec.parts())}",
                      f"# task {task_id}, run seed {seed} -> episode seed {ep_seed}, step 0",
                      f"# templates: {', '.join(q.templates)}",
                      f"# answer schema: {q.schema.__name__ if q.schema else 'none (free text)'}"]
            entry, paths = _write_query(q, i, header, out, detector)
            index.append(entry)
            written += paths
        meta = out / "index.json"
        meta.write_text(json.dumps({
            "task": task_id, "strategy": spec.to_dict(), "seed": seed, "episode_seed": ep_seed,
            "step": 0, "visual_elements": list(task.enabled_elements), "queries": index,
            "requests_per_step": len(index),
            "note": "what the first step would send; no model was called"}, indent=2) + "\n")
        written.append(meta)
    finally:
        task.close()
    return written
