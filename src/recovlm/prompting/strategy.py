"""Prompt strategies: the paper's three optimizations as independent switches.

A :class:`Strategy` is a small frozen dataclass of *parts*; the four presets are the rows of
the paper's ablation ladder (Table II). New strategies are ``Strategy(**parts)``, registered
with :func:`register_strategy` or parsed from a spec string such as
``"relative+decompose_axes"`` (a preset, then ``+part`` / ``-part`` switches).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from typing import Any, Literal

ActionSpace = Literal["continuous", "discrete"]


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
    """

    name: str = "custom"
    visual_elements: bool = False
    action_space: ActionSpace = "discrete"
    decompose_detector_corrector: bool = False
    decompose_axes: bool = False
    view_labels: bool = True
    action_arrows: bool = False

    def __post_init__(self) -> None:
        if self.action_space not in ("continuous", "discrete"):
            raise ValueError(f"action_space must be 'continuous' or 'discrete', "
                             f"not {self.action_space!r}")

    @property
    def continuous(self) -> bool:
        return self.action_space == "continuous"

    def parts(self) -> dict[str, Any]:
        return {k: v for k, v in asdict(self).items() if k != "name"}

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


PRESETS: dict[str, Strategy] = {
    "original": Strategy("original", visual_elements=False, action_space="continuous"),
    "relative": Strategy("relative", visual_elements=False, action_space="discrete"),
    "decomposed": Strategy("decomposed", visual_elements=False, action_space="discrete",
                           decompose_detector_corrector=True, decompose_axes=True),
    "full": Strategy("full", visual_elements=True, action_space="discrete",
                     decompose_detector_corrector=True, decompose_axes=True),
}
STRATEGIES: dict[str, Strategy] = dict(PRESETS)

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
        raise ValueError(f"unknown prompt strategy {head!r}; known: {', '.join(STRATEGIES)} "
                         f"(compose as e.g. 'relative+decompose_axes')")
    changes: dict[str, Any] = {}
    for tok in mods:
        sign, body = tok[0], tok[1:]
        body = _ALIASES.get(body, body)
        if "=" in body:
            key, value = body.split("=", 1)
            if key == "action_space":
                changes[key] = value
                continue
            changes[key] = value.lower() in ("1", "true", "yes", "on")
        else:
            key = body
            changes[key] = sign == "+"
        if key not in _BOOL_PARTS and key != "action_space":
            raise ValueError(f"unknown strategy part {key!r} in {spec!r}; parts: "
                             f"{', '.join(_BOOL_PARTS + ('action_space',))}")
    return replace(STRATEGIES[head], name=spec, **changes)
