"""Prompt strategies: the paper's three optimizations as independent switches.

A :class:`Strategy` is a small frozen dataclass of *parts*; the four presets ``original``,
``relative``, ``decomposed`` and ``full`` are the rows of the paper's ablation ladder
(Table II), asked and applied as the paper's code release does (see ``docs/fidelity.md``):
per-axis reasoning and summary turns in one conversation, every axis moved in the same step,
"aligned"/stop as no move. recovlm's earlier loop (one shared detector query, one axis per
step chosen by a large/small offset, stop ends the episode, a reasoning field in every
answer) is kept as the presets ``recovlm_original`` ... ``recovlm_full`` so an ablation can
compare the two. New strategies are ``Strategy(**parts)``, registered with
:func:`register_strategy` or parsed from a spec string such as ``"relative+decompose_axes"``
or ``"full+axis_combination=one"`` (a preset, then ``+part`` / ``-part`` / ``+part=value``).
"""

from __future__ import annotations

import re
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any, Literal

from recovlm.tasks.style import ElementStyle

ActionSpace = Literal["continuous", "discrete"]
MarkerColor = Literal["default", "red", "yellow"]
PositionWording = Literal["relative", "absolute"]
SummaryWording = Literal["default", "brief"]
ImageDetail = Literal["default", "low", "high", "auto"]
Crop = Literal["none", "elements"]
DetectorScope = Literal["per_axis", "shared"]
AxisCombination = Literal["all", "one"]
Wording = Literal["recovlm", "paper"]
#: the parts that take one of a few words, with their allowed values
CHOICE_PARTS: dict[str, tuple[str, ...]] = {
    "action_space": ("continuous", "discrete"),
    "detector_scope": ("per_axis", "shared"),
    "axis_combination": ("all", "one"),
    "marker_color": ("default", "red", "yellow"),
    "position_wording": ("relative", "absolute"),
    "summary_wording": ("default", "brief"),
    "image_detail": ("default", "low", "high", "auto"),
    "crop": ("none", "elements"),
    "wording": ("recovlm", "paper"),
}
#: numeric knobs: (type, lowest, highest); ``None`` bounds are open
NUMERIC_PARTS: dict[str, tuple[type, float | None, float | None]] = {
    "marker_scale": (float, 0.2, 4.0),
    "marker_opacity": (float, 0.05, 1.0),
    "box_thickness": (int, 1, 8),
    "grid": (int, 0, 16),
    "image_size": (int, 0, 4096),
    "crop_margin": (float, 0.0, 0.5),
    "temperature": (float, -1.0, 2.0),
}
#: the knobs an optimizer searches beyond the paper's parts (:mod:`recovlm.optimize`): each
#: one's default is today's behaviour, and a knob at its default is left out of
#: :meth:`Strategy.parts`, so every preset, and every run folder made before the knobs,
#: keeps its identity
STYLE_PARTS = ("marker_scale", "marker_color", "marker_opacity", "box_thickness",
               "box_labels", "grid", "image_size", "crop", "crop_margin", "position_wording",
               "summary_wording",
               "instructions", "temperature", "image_detail", "wording")


@dataclass(frozen=True)
class Strategy:
    """How one motion-level step is asked of a VLM.

    - ``visual_elements``: key visual elements are shown in the image *and* named in the text
      (optimization 1). Off: only the elements that belong to the task's original scene.
    - ``action_space``: ``continuous`` asks for a move in metres (degrees for rotation) in
      the world frame; ``discrete`` asks for one of the task's relative-position actions
      (optimization 2).
    - ``decompose_detector_corrector``: a Failure Detector query asks for a free-text
      analysis first; Failure Correction queries then turn it into a structured action
      (optimization 3a).
    - ``decompose_axes``: one 1D query per axis of the task's action set (optimization 3b).
    - ``view_labels``: write the camera's name on each image when a query sends several
      images (a neutral aid; not a key visual element).
    - ``action_arrows``: draw the action directions as labelled arrows in a corner of each
      image (an extra visual prompt, off in every preset).

    How the queries are asked and applied (the paper's loop by default):

    - ``detector_scope`` (with both decompositions): ``per_axis`` asks one free-text
      reasoning query per axis, each followed by its summary query in the same conversation
      (the release's ``prompt_relative_decompose_c2``); ``shared`` asks one detector query
      about all axes whose analysis every per-axis correction quotes.
    - ``summary_in_conversation``: the Failure Correction query continues the detector's
      conversation (the images are not sent again; the model reads its own answer). Off: a
      new request that quotes the analysis and sends the images again.
    - ``axis_combination``: ``all`` moves every axis that is not aligned in the same step
      (the release's ``combined_action = hor + ver``); ``one`` moves one axis per step, the
      one with a ``large`` offset first, round-robin on ties (needs the ``offset`` field).
    - ``stop_ends_episode``: a ``stop`` answer (every axis aligned) ends the episode. Off (the
      paper): it is a step with no move and the episode runs to its step limit.
    - ``analysis_field``: structured answers carry a short ``analysis`` string before the
      action (the paper's answers are the action alone).

    Style knobs (what ``recovlm optimize`` searches; every default is the paper's look and
    wording, so no preset changes):

    - scene elements: ``marker_scale`` (the task's small markers, e.g. target-reach's red
      square, grown or shrunk in the scene, and their stated size with them),
      ``marker_color`` (``default`` or another colour word, said in the text too),
      ``marker_opacity``; detector boxes: ``box_thickness``, ``box_labels``;
    - 2D overlays: ``grid`` (a coordinate grid of N cells a side, 0: none) and
      ``image_size`` (the longest side of every image sent, 0: as rendered);
    - ``crop`` (``none``, or ``elements``: each image sent is cut to a box around the things
      the prompt names by a colour, found in the image's own pixels, with ``crop_margin``
      times the frame's shorter side around them; the frame's aspect ratio, never
      upsampled, never rotated or flipped, so every direction the words state still holds:
      :func:`recovlm.prompting.visual.crop_box`);
    - text: ``position_wording`` (``relative``: "the relative position of X to Y";
      ``absolute``: "where X and Y are in the image"), ``summary_wording``, and
      ``instructions``, a free-text paragraph added to the system message (what gepa
      evolves);
    - model: ``temperature`` (-1: the client's default) and ``image_detail`` (OpenAI's
      ``detail``; ``default``: the client's).

    ``wording``: whose words ask it. ``recovlm`` (the default): recovlm's templates, which
    state sizes, the step, what each action does in the image and an ``aligned`` option with
    its tolerance, answered in JSON. ``paper``: the paper's code release's own text for the
    task and rung (``prompts/motion/<task>/paper/``), changed only where a word would be
    false of the image, with its answer options (two directions per axis, no ``aligned``)
    and its parsing (keywords in parentheses, read from free text); a task the release has
    no words for is refused by name.
    """

    name: str = "custom"
    visual_elements: bool = False
    action_space: ActionSpace = "discrete"
    decompose_detector_corrector: bool = False
    decompose_axes: bool = False
    view_labels: bool = True
    action_arrows: bool = False
    detector_scope: DetectorScope = "per_axis"
    summary_in_conversation: bool = True
    axis_combination: AxisCombination = "all"
    stop_ends_episode: bool = False
    analysis_field: bool = False
    marker_scale: float = 1.0
    marker_color: MarkerColor = "default"
    marker_opacity: float = 1.0
    box_thickness: int = 2
    box_labels: bool = True
    grid: int = 0
    image_size: int = 0
    crop: Crop = "none"
    crop_margin: float = 0.1
    position_wording: PositionWording = "relative"
    summary_wording: SummaryWording = "default"
    instructions: str = ""
    temperature: float = -1.0
    image_detail: ImageDetail = "default"
    wording: Wording = "recovlm"

    def __post_init__(self) -> None:
        if not isinstance(self.name, str):
            raise ValueError(f"a strategy's name must be text, not {self.name!r}")
        for f in fields(self):  # a quoted "false" in a file must not turn a part on
            value = getattr(self, f.name)
            if isinstance(f.default, bool) and not isinstance(value, bool):
                raise ValueError(f"{f.name} must be true or false, not {value!r}")
        for part, allowed in CHOICE_PARTS.items():
            value = getattr(self, part)
            if value not in allowed:
                raise ValueError(f"{part} must be one of {', '.join(map(repr, allowed))}, "
                                 f"not {value!r}")
        for part, (kind, lo, hi) in NUMERIC_PARTS.items():
            value = getattr(self, part)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or (
                    kind is int and value != int(value)):
                raise ValueError(f"{part} must be {'an integer' if kind is int else 'a number'}"
                                 f", not {value!r}")
            if (lo is not None and value < lo) or (hi is not None and value > hi):
                raise ValueError(f"{part} must be within [{lo}, {hi}], not {value!r}")
            object.__setattr__(self, part, kind(value))
        if not isinstance(self.instructions, str):
            raise ValueError(f"instructions must be text, not {type(self.instructions).__name__}")

    @property
    def continuous(self) -> bool:
        return self.action_space == "continuous"

    def parts(self) -> dict[str, Any]:
        """The parts that say how a step is asked; style knobs only where they differ from
        their default (so a preset's parts are what they were before the knobs existed)."""
        return {k: v for k, v in asdict(self).items()
                if k != "name" and (k not in STYLE_PARTS or v != _DEFAULTS[k])}

    @property
    def element_style(self) -> ElementStyle:
        """What the scene's key visual elements look like under this strategy."""
        return ElementStyle(self.marker_scale, self.marker_color, self.marker_opacity,
                            self.box_thickness, self.box_labels)

    def model_params(self) -> dict[str, Any]:
        """Per-call sampling parameters this strategy sets (none by default)."""
        return {} if self.temperature < 0 else {"temperature": self.temperature}

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, **self.parts()}


_DEFAULTS = {f.name: f.default for f in fields(Strategy)}

#: recovlm's loop before it followed the paper's (kept for ablations; see the class docstring)
RECOVLM_LOOP = dict(detector_scope="shared", summary_in_conversation=False,
                    axis_combination="one", stop_ends_episode=True, analysis_field=True)

PRESETS: dict[str, Strategy] = {
    "original": Strategy("original", visual_elements=False, action_space="continuous"),
    "relative": Strategy("relative", visual_elements=False, action_space="discrete"),
    "decomposed": Strategy("decomposed", visual_elements=False, action_space="discrete",
                           decompose_detector_corrector=True, decompose_axes=True),
    "full": Strategy("full", visual_elements=True, action_space="discrete",
                     decompose_detector_corrector=True, decompose_axes=True),
}
PRESETS.update({f"recovlm_{name}": replace(s, name=f"recovlm_{name}", **RECOVLM_LOOP)
                for name, s in list(PRESETS.items())})
STRATEGIES: dict[str, Strategy] = dict(PRESETS)
#: the motion-level strategy when none is named: the paper's full optimizations
DEFAULT_STRATEGY = "full"

_BOOL_PARTS = tuple(f.name for f in fields(Strategy) if f.type in ("bool", bool))
_ALIASES = {"kve": "visual_elements", "elements": "visual_elements",
            "detector": "decompose_detector_corrector", "axes": "decompose_axes",
            "discrete": "action_space=discrete", "continuous": "action_space=continuous"}


def register_strategy(strategy: Strategy, *, overwrite: bool = False) -> Strategy:
    if strategy.name in STRATEGIES and not overwrite and STRATEGIES[strategy.name] != strategy:
        raise ValueError(f"strategy {strategy.name!r} is already registered")
    STRATEGIES[strategy.name] = strategy
    return strategy


def strategy_ids() -> list[str]:
    return list(STRATEGIES)


def with_wording(spec: "str | None", wording: "str | None") -> "str | None":
    """A strategy spec asked in ``wording`` (``paper`` | ``recovlm``; ``None``: as it is):
    ``full`` -> ``full+wording=paper``, so the name every table and folder shows says it."""
    if wording is None or spec is None:
        return spec
    if wording not in CHOICE_PARTS["wording"]:
        raise ValueError(f"wording must be one of {', '.join(CHOICE_PARTS['wording'])}, "
                         f"not {wording!r}")
    base = unworded(spec)
    if base.lower().endswith((".yaml", ".yml")):
        if get_strategy(base).wording != wording:
            raise ValueError(f"strategy file {base} is worded {get_strategy(base).wording!r};"
                             f" set 'wording: {wording}' under its parts to ask it so")
        return base
    if get_strategy(base).wording == wording:
        return base
    return f"{base}+wording={wording}"


def unworded(spec: str) -> str:
    """A strategy spec without its wording part: ``full+wording=paper`` -> ``full``."""
    return re.sub(r"\+wording=\w+", "", spec)


def strategy_label(spec: "str | None") -> str:
    """A strategy spec as a narrow table shows it: ``full+wording=paper`` -> ``full (paper)``."""
    if not spec:
        return "-"
    return unworded(spec) + (" (paper)" if "+wording=paper" in spec else "")


def get_strategy(spec: "str | Strategy | dict[str, Any]") -> Strategy:
    """A strategy from a registered name, a dict of parts, a spec string, or a strategy file.

    Spec strings: ``PRESET[+PART|-PART|+PART=VALUE]...``, e.g. ``relative+decompose_axes``,
    ``full-visual_elements``, ``original+detector``, ``full+marker_scale=2``. Part aliases:
    ``kve``, ``detector``, ``axes``, ``discrete``, ``continuous``. A path ending in ``.yaml``
    or ``.yml`` is a strategy file (:func:`load_strategy_file`), e.g. what ``recovlm
    optimize`` writes.
    """
    if isinstance(spec, Strategy):
        return spec
    if isinstance(spec, dict):
        parts = dict(spec)
        base_name = parts.pop("base", "")
        if base_name and base_name not in STRATEGIES:
            from recovlm.registry import unknown_message
            raise ValueError(unknown_message("prompt strategy", base_name, list(STRATEGIES)))
        base = STRATEGIES.get(base_name, Strategy())
        name = parts.pop("name", "custom")
        check_part_names(parts, "strategy parts")
        return replace(base, name=name, **parts)
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"a prompt strategy is required: one of {', '.join(STRATEGIES)}")
    spec = spec.strip()
    if spec in STRATEGIES:
        return STRATEGIES[spec]
    if spec.lower().endswith((".yaml", ".yml")):
        return load_strategy_file(spec)
    tokens = spec.replace("-", " -").replace("+", " +").split()
    head, mods = tokens[0], tokens[1:]
    if head not in STRATEGIES:
        from recovlm.registry import unknown_message
        raise ValueError(unknown_message("prompt strategy", head, list(STRATEGIES))
                         + " (compose as e.g. 'relative+decompose_axes')")
    return replace(STRATEGIES[head], name=spec, **_spec_changes(spec, mods))


def _spec_changes(spec: str, mods: list[str]) -> dict[str, Any]:
    """The ``+part`` / ``-part`` / ``+part=value`` tokens of a spec string as part values."""
    changes: dict[str, Any] = {}
    for tok in mods:
        sign, body = tok[0], tok[1:]
        body = _ALIASES.get(body, body)
        if "=" in body:
            key, value = body.split("=", 1)
            if key in CHOICE_PARTS:
                changes[key] = value
            elif key in NUMERIC_PARTS:
                try:
                    changes[key] = NUMERIC_PARTS[key][0](float(value))
                except ValueError:
                    raise ValueError(f"{key} in {spec!r} must be a number, not {value!r}") from None
            elif value.lower() in ("1", "true", "yes", "on"):
                changes[key] = True
            elif value.lower() in ("0", "false", "no", "off"):
                changes[key] = False
            else:
                raise ValueError(f"{key} in {spec!r} must be true or false, not {value!r}")
        else:
            key = body
            changes[key] = sign == "+"
        if key not in _BOOL_PARTS and key not in CHOICE_PARTS and key not in NUMERIC_PARTS:
            raise ValueError(f"unknown strategy part {key!r} in {spec!r}; parts: "
                             f"{', '.join(_BOOL_PARTS + tuple(CHOICE_PARTS) + tuple(NUMERIC_PARTS))}")
    return changes


def check_part_names(parts: dict[str, Any], where: str) -> None:
    """Unknown part names are one clear error (with the closest known name)."""
    known = [f.name for f in fields(Strategy) if f.name != "name"]
    for key in parts:
        if key not in known:
            from recovlm.registry import unknown_message
            raise ValueError(f"{where}: " + unknown_message("strategy part", str(key), known))


#: the first key of a strategy file, with the format's version
FILE_MARKER = "recovlm_strategy"
#: the parts a strategy file keeps under ``templates:`` (free text) rather than ``parts:``
TEMPLATE_PARTS = ("instructions",)


def strategy_file_data(strategy: Strategy, **extra: Any) -> dict[str, Any]:
    """The YAML form of a strategy: every part (so the file means the same thing when a
    default changes) and its free-text templates; ``extra`` keys (provenance) go last."""
    parts = {k: v for k, v in asdict(strategy).items()
             if k != "name" and k not in TEMPLATE_PARTS}
    templates = {k: getattr(strategy, k) for k in TEMPLATE_PARTS}
    return {FILE_MARKER: 1, "name": strategy.name, "parts": parts, "templates": templates,
            **extra}


def save_strategy_file(strategy: Strategy, path: "str | Path", **extra: Any) -> Path:
    import yaml
    path = Path(path)
    path.write_text(yaml.safe_dump(strategy_file_data(strategy, **extra), sort_keys=False,
                                   allow_unicode=True, width=100), encoding="utf-8")
    return path


def load_strategy_file(path: "str | Path") -> Strategy:
    """A strategy file: ``recovlm_strategy: 1``, ``name``, ``parts`` (a mapping of part ->
    value, optionally ``base: PRESET``), ``templates`` (free text, e.g. ``instructions``).
    Anything malformed is a :class:`ValueError` that names the file and the key."""
    from recovlm import plainyaml
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"strategy file {path} does not exist")
    try:
        data = plainyaml.load(path.read_text(encoding="utf-8"))
    except Exception as err:  # the YAML reader's own error, with its line
        raise ValueError(f"strategy file {path}: not valid YAML: {err}") from None
    if not isinstance(data, dict) or data.get(FILE_MARKER) != 1:
        raise ValueError(f"strategy file {path}: expected a mapping starting with "
                         f"'{FILE_MARKER}: 1' (as `recovlm optimize` writes)")
    parts, templates = data.get("parts") or {}, data.get("templates") or {}
    for key, value in (("parts", parts), ("templates", templates)):
        if not isinstance(value, dict):
            raise ValueError(f"strategy file {path}: '{key}' must be a mapping")
    bad = sorted(set(templates) - set(TEMPLATE_PARTS))
    if bad:
        raise ValueError(f"strategy file {path}: unknown template {bad[0]!r}; templates: "
                         f"{', '.join(TEMPLATE_PARTS)}")
    try:
        return get_strategy({**parts, **templates, "name": str(data.get("name") or path.stem)})
    except (TypeError, ValueError) as err:
        raise ValueError(f"strategy file {path}: {err}") from None
