"""Prompt text lives in template files under ``recovlm/prompts/motion/`` (package data).

Lookup for a part (``system``, ``original``, ``relative``, ``detector``, ``correction``,
``axis``): ``motion/<task-id>/<part>.j2`` first, then ``motion/generic/<part>.j2``. Per-task
facts (names of things with and without key visual elements, element descriptions, camera
labels, which elements belong to the original scene, wording) come from
``motion/<task-id>/task.yaml`` (which may ``extends:`` a shared one); a task without one falls
back to :meth:`MotionTask.description` only where the key visual elements are shown, since
those names mention them. A user can point ``RECOVLM_PROMPTS`` (or
``prompt_dir=``, a config's ``options: {prompt_dir: DIR}``) at a folder with the same layout
to override any file.

Templates run in Jinja's immutable sandbox with no globals but ``range``, ``dict`` and
``namespace``: a template (a user's folder, a shared config) cannot reach Python's objects,
the environment (an API key) or the shell. A user's folder is checked when it is first used:
it must be a folder, and each of its ``.j2`` files must parse and touch no ``_``-attribute and
no unknown global, each fault one line naming the file and line (:class:`PromptDirError`).
"""

from __future__ import annotations

import os
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

import jinja2
import jinja2.nodes
from jinja2.sandbox import ImmutableSandboxedEnvironment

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


#: the only globals a prompt template sees
TEMPLATE_GLOBALS = ("range", "dict", "namespace")


class PaperWordingError(ValueError):
    """``wording: paper`` for a task (or query) the paper's release has no words for."""


class PromptDirError(ValueError):
    """A user's prompt folder that cannot be used (missing, or a template that does not parse
    or reaches outside the sandbox): one line naming the file."""


@lru_cache(maxsize=8)
def environment(prompt_dir: str | None = None) -> jinja2.Environment:
    env = ImmutableSandboxedEnvironment(
        loader=jinja2.FileSystemLoader(_search_path(prompt_dir)),
        undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True,
        keep_trailing_newline=False, autoescape=False)
    env.globals = {k: v for k, v in env.globals.items() if k in TEMPLATE_GLOBALS}
    user = prompt_dir or os.environ.get("RECOVLM_PROMPTS")
    if user:
        check_prompt_dir(Path(user), env)
    return env


def check_prompt_dir(root: Path, env: jinja2.Environment) -> None:
    """Refuse a user prompt folder that is missing, or one of whose templates does not parse,
    reads a ``_``-attribute (the way out of every Jinja sandbox escape) or names a global
    that templates do not have."""
    if not root.is_dir():
        raise PromptDirError(f"prompt folder {root} is not a folder (RECOVLM_PROMPTS or "
                             "prompt_dir)")
    for path in sorted(root.rglob("*.j2")):
        try:
            source = path.read_text(encoding="utf-8")
            tree = env.parse(source, name=str(path))
        except UnicodeDecodeError:
            raise PromptDirError(f"{path}: not UTF-8 text") from None
        except OSError as err:
            raise PromptDirError(f"{path}: cannot be read ({err.strerror or err})") from None
        except jinja2.TemplateSyntaxError as err:
            raise PromptDirError(f"{path}:{err.lineno}: {err.message}") from None
        for node in tree.find_all((jinja2.nodes.Getattr, jinja2.nodes.Getitem)):
            key = node.attr if isinstance(node, jinja2.nodes.Getattr) else (
                node.arg.value if isinstance(node.arg, jinja2.nodes.Const) else None)
            if isinstance(key, str) and key.startswith("_"):
                raise PromptDirError(f"{path}:{node.lineno}: reads {key!r}; prompt templates "
                                     "may not reach Python internals")
        for node in tree.find_all(jinja2.nodes.Const):  # |attr('__class__'), ['__x__']...
            if isinstance(node.value, str) and node.value.startswith("__"):
                raise PromptDirError(f"{path}:{node.lineno}: names {node.value!r}; prompt "
                                     "templates may not reach Python internals")
        for node in tree.find_all(jinja2.nodes.Name):
            if node.ctx == "load" and node.name in _JINJA_DEFAULT_GLOBALS \
                    and node.name not in TEMPLATE_GLOBALS:
                raise PromptDirError(f"{path}:{node.lineno}: uses {node.name!r}, which prompt "
                                     f"templates do not have (they have "
                                     f"{', '.join(TEMPLATE_GLOBALS)})")


_JINJA_DEFAULT_GLOBALS = frozenset(jinja2.Environment().globals)


def paper_worded_tasks(prompt_dir: str | None = None) -> list[str]:
    """The motion tasks the paper's release has words for (``motion/<task>/paper/``)."""
    return sorted({p.parent.parent.name for root in _search_path(prompt_dir)
                   for p in (Path(root) / "motion").glob("*/paper/*.j2")})


def template_name(task_id: str, part: str, prompt_dir: str | None = None,
                  wording: str = "recovlm") -> str:
    """The template file that renders ``part`` for ``task_id`` (task-specific or generic);
    with ``wording="paper"``, the release's words for it (``motion/<task>/paper/<part>.j2``)
    and nothing else: a task or part the release has no words for is one clear error."""
    env = environment(prompt_dir)
    if wording == "paper":
        name = f"motion/{task_id}/paper/{part}.j2"
        try:
            env.get_template(name)
            return name
        except jinja2.TemplateNotFound:
            tasks = paper_worded_tasks(prompt_dir)
            raise PaperWordingError(
                f"the paper's release has no words for {task_id!r} ({part} query); "
                f"--wording paper exists for {', '.join(tasks) or 'no task'}; use --wording "
                f"recovlm for {task_id}") from None
    for name in (f"motion/{task_id}/{part}.j2", f"motion/generic/{part}.j2"):
        try:
            env.get_template(name)
            return name
        except jinja2.TemplateNotFound:
            continue
    raise FileNotFoundError(f"no prompt template for part {part!r} (task {task_id!r}) in "
                            f"{_search_path(prompt_dir)}")


def render(task_id: str, part: str, context: dict[str, Any],
           prompt_dir: str | None = None, wording: str = "recovlm") -> str:
    name = template_name(task_id, part, prompt_dir, wording)
    try:
        text = environment(prompt_dir).get_template(name).render(**context)
    except jinja2.exceptions.SecurityError as err:
        raise PromptDirError(f"prompt template {name}: {err}") from None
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
    three grasp variants share ``motion/grasp/task.yaml``), or ``extends: [a, b]`` to start
    from both, ``b`` over ``a``: its own keys win, and mappings (``names``, ``elements``,
    ``cameras``...) are merged key by key.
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
            bases = data.pop("extends", None)
            merged: dict[str, Any] = {}
            for base_name in [] if bases is None else bases if isinstance(bases, list) else [bases]:
                base = _load_facts(str(base_name), prompt_dir, (*seen, name))
                if not base:
                    raise FileNotFoundError(f"{path}: extends {base_name!r}, but there is no "
                                            f"motion/{base_name}/task.yaml")
                merged = _merge_facts(merged, base)
            return _merge_facts(merged, data)
    return {}


def _merge_facts(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over``'s keys win; mappings are merged key by key."""
    merged = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = {**merged[key], **value}
        else:
            merged[key] = value
    return merged
