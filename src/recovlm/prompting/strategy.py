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

from dataclasses import asdict, dataclass, fields, replace
from typing import Any, Literal

ActionSpace = Literal["continuous", "discrete"]
DetectorScope = Literal["per_axis", "shared"]
AxisCombination = Literal["all", "one"]
#: the parts that take one of a few words, with their allowed values
CHOICE_PARTS: dict[str, tuple[str, ...]] = {
    "action_space": ("continuous", "discrete"),
    "detector_scope": ("per_axis", "shared"),
    "axis_combination": ("all", "one"),
}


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

    def __post_init__(self) -> None:
        for part, allowed in CHOICE_PARTS.items():
            value = getattr(self, part)
            if value not in allowed:
                raise ValueError(f"{part} must be one of {', '.join(map(repr, allowed))}, "
                                 f"not {value!r}")

    @property
    def continuous(self) -> bool:
        return self.action_space == "continuous"

    def parts(self) -> dict[str, Any]:
        return {k: v for k, v in asdict(self).items() if k != "name"}

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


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


def get_strategy(spec: "str | Strategy | dict[str, Any]") -> Strategy:
    """A strategy from a registered name, a dict of parts, or a spec string.

    Spec strings: ``PRESET[+PART|-PART|+PART=VALUE]...``, e.g. ``relative+decompose_axes``,
    ``full-visual_elements``, ``original+detector``. Part aliases: ``kve``, ``detector``,
    ``axes``, ``discrete``, ``continuous``.
    """
    if isinstance(spec, Strategy):
        return spec
    if isinstance(spec, dict):
        parts = dict(spec)
        base = STRATEGIES.get(parts.pop("base", ""), Strategy())
        name = parts.pop("name", "custom")
        return replace(base, name=name, **parts)
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"a prompt strategy is required: one of {', '.join(STRATEGIES)}")
    spec = spec.strip()
    if spec in STRATEGIES:
        return STRATEGIES[spec]
    tokens = spec.replace("-", " -").replace("+", " +").split()
    head, mods = tokens[0], tokens[1:]
    if head not in STRATEGIES:
        from recovlm.registry import unknown_message
        raise ValueError(unknown_message("prompt strategy", head, list(STRATEGIES))
                         + " (compose as e.g. 'relative+decompose_axes')")
    changes: dict[str, Any] = {}
    for tok in mods:
        sign, body = tok[0], tok[1:]
        body = _ALIASES.get(body, body)
        if "=" in body:
            key, value = body.split("=", 1)
            if key in CHOICE_PARTS:
                changes[key] = value
                continue
            changes[key] = value.lower() in ("1", "true", "yes", "on")
        else:
            key = body
            changes[key] = sign == "+"
        if key not in _BOOL_PARTS and key not in CHOICE_PARTS:
            raise ValueError(f"unknown strategy part {key!r} in {spec!r}; parts: "
                             f"{', '.join(_BOOL_PARTS + tuple(CHOICE_PARTS))}")
    return replace(STRATEGIES[head], name=spec, **changes)
