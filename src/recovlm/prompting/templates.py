"""Prompt text lives in template files under ``recovlm/prompts/motion/`` (package data).

Lookup for a part (``system``, ``original``, ``relative``, ``detector``, ``correction``,
``axis``): ``motion/<task-id>/<part>.j2`` first, then ``motion/generic/<part>.j2``. Per-task
facts (names of things with and without key visual elements, element descriptions, camera
labels, which elements belong to the original scene, wording) come from
``motion/<task-id>/task.yaml`` (which may ``extends:`` a shared one); a task without one falls
back to :meth:`MotionTask.description` only where the key visual elements are shown, since
those names mention them. A user can point ``RECOVLM_PROMPTS`` (or
``prompt_dir=``) at a folder with the same layout to override any file.
"""

from __future__ import annotations

import os
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

import jinja2
import yaml

from recovlm import plainyaml

ANALYSIS_PLACEHOLDER = ("<<DETECTOR ANALYSIS: filled in at run time with the Failure "
                        "Detector's free-text answer to the previous query>>")


def builtin_prompt_dir() -> Path:
    return Path(str(resources.files("recovlm") / "prompts"))


def _search_path(prompt_dir: str | Path | None) -> list[str]:
    dirs = []
    extra = prompt_dir or os.environ.get("RECOVLM_PROMPTS")
    if extra:
        dirs.append(str(extra))
    dirs.append(str(builtin_prompt_dir()))
    return dirs


@lru_cache(maxsize=8)
def environment(prompt_dir: str | None = None) -> jinja2.Environment:
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(_search_path(prompt_dir)),
                             undefined=jinja2.StrictUndefined, trim_blocks=True,
                             lstrip_blocks=True, keep_trailing_newline=False,
                             autoescape=False)
    return env


def template_name(task_id: str, part: str, prompt_dir: str | None = None) -> str:
    """The template file that renders ``part`` for ``task_id`` (task-specific or generic)."""
    env = environment(prompt_dir)
    for name in (f"motion/{task_id}/{part}.j2", f"motion/generic/{part}.j2"):
        try:
            env.get_template(name)
            return name
        except jinja2.TemplateNotFound:
            continue
    raise FileNotFoundError(f"no prompt template for part {part!r} (task {task_id!r}) in "
                            f"{_search_path(prompt_dir)}")


def render(task_id: str, part: str, context: dict[str, Any],
           prompt_dir: str | None = None) -> str:
    name = template_name(task_id, part, prompt_dir)
    text = environment(prompt_dir).get_template(name).render(**context)
    # collapse the blank lines that template logic leaves behind
    lines, blank = [], False
    for line in text.strip().splitlines():
        if not line.strip():
            if not blank:
                lines.append("")
            blank = True
        else:
            lines.append(line.rstrip())
            blank = False
    return "\n".join(lines)


@lru_cache(maxsize=32)
def task_facts(task_id: str, prompt_dir: str | None = None) -> dict[str, Any]:
    """``motion/<task-id>/task.yaml`` (first found on the search path), or ``{}``.

    A file may say ``extends: <folder>`` to start from ``motion/<folder>/task.yaml`` (e.g. the
    three grasp variants share ``motion/grasp/task.yaml``): its own keys win, and mappings
    (``names``, ``elements``, ``cameras``...) are merged key by key.
    """
    return _load_facts(task_id, prompt_dir, ())


def _load_facts(name: str, prompt_dir: str | None, seen: tuple[str, ...]) -> dict[str, Any]:
    if name in seen:
        raise ValueError(f"task.yaml 'extends' loop: {' -> '.join((*seen, name))}")
    for root in _search_path(prompt_dir):
        path = Path(root) / "motion" / name / "task.yaml"
        if path.is_file():
            data = plainyaml.load(path.read_text()) or {}
            if not isinstance(data, dict):
                raise ValueError(f"{path}: expected a mapping")
            base_name = data.pop("extends", None)
            if base_name is None:
                return data
            base = _load_facts(str(base_name), prompt_dir, (*seen, name))
            if not base:
                raise FileNotFoundError(f"{path}: extends {base_name!r}, but there is no "
                                        f"motion/{base_name}/task.yaml")
            merged = dict(base)
            for key, value in data.items():
                if isinstance(value, dict) and isinstance(merged.get(key), dict):
                    merged[key] = {**merged[key], **value}
                else:
                    merged[key] = value
            return merged
    return {}
