"""The monitor of a build (:mod:`.build`): what looks at a checked skill's expected and
observed image and, on a failure, says what went wrong and which skills to run.

The paper's loop needs one question answered after every Pick and Place: does the observation
match the expected outcome, and if not, what recovers it. Both recoverers answer it behind one
interface (:class:`Look`), so a build runs the same with either, and its record says what each
look cost:

:class:`ReferenceMonitor`
    the classical colour-blob recoverer (:mod:`.reference_recoverer`): no model, no calls.
:class:`VLMMonitor`
    the VLM recoverer's conversation (:meth:`.vlm_recoverer.VLMRecoverer.look`) with the
    build's task in words (``prompts/tasklevel/build_task_<phase>.txt``); every request is
    counted with its cost.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol

from pydantic import BaseModel, Field

from recovlm.skills.state import PlacedBrick
from recovlm.vlm.options import ModelOptions


class Look(BaseModel):
    """One look at an (expected, observed) image pair."""

    detected: bool
    failure_type: str  # a failure id, ``none``, ``other``, ``unnamed`` or ``no_answer``
    reason: str = ""
    plan: list[str] = Field(default_factory=list)
    calls: int = 0  # model requests made (cached answers included)
    cached_calls: int = 0
    cost_usd: float = 0.0
    turns: list[dict[str, Any]] = Field(default_factory=list)
    error: str | None = None


class Monitor(Protocol):
    name: str
    strategy: str | None
    model: str | None

    def look(self, expected: Path, observed: Path, phase: str, target_color: str,
             task: str) -> Look: ...


def describe_bricks(bricks: list[PlacedBrick]) -> str:
    """The build's structure in words, in build order ("red on the baseplate, green on the
    red brick"), so a model knows what the finished model is without slot numbers."""
    below = {(b.slot.x, b.slot.level): b.color for b in bricks}
    words = []
    for b in bricks:
        under = below.get((b.slot.x, b.slot.level - 1)) if b.slot.level else None
        words.append(f"{b.color} on the {under} brick" if under else f"{b.color} on the baseplate")
    return ", ".join(words)


def build_task(bricks: list[PlacedBrick], phase: str, target_color: str) -> str:
    """What the robot is doing at a check, from ``build_task_<phase>.txt``."""
    from .vlm_recoverer import prompt

    if phase not in ("pick", "place"):
        raise ValueError(f"a build checks pick and place steps, not {phase!r}")
    n = len(bricks)
    return prompt(f"build_task_{phase}").format(size=f"{n} brick" + ("s" if n != 1 else ""),
                                                 bricks=describe_bricks(bricks),
                                                 target_color=target_color)


class ReferenceMonitor:
    """The reference recoverer, reading the two saved images (PNG: lossless, so it sees the
    rendered pixels)."""

    name = "reference"
    strategy: str | None = None
    model: str | None = None

    def __init__(self) -> None:
        from .reference_recoverer import ReferenceRecoverer

        self.recoverer = ReferenceRecoverer()

    def look(self, expected: Path, observed: Path, phase: str, target_color: str,
             task: str) -> Look:
        det = self.recoverer.recover(expected, observed, phase, target_color)
        return Look(detected=det.detected, failure_type=det.failure_type, reason=det.reason,
                    plan=list(det.plan))


class VLMMonitor:
    """A :class:`~.vlm_recoverer.VLMRecoverer` looking at a build's checks: the same prompts
    as the suites, with the build's task text. No verified replanning: in a build the plan is
    executed and the result looked at again (the build's rounds)."""

    name = "vlm"

    def __init__(self, recoverer: Any) -> None:
        self.recoverer = recoverer
        self.strategy = recoverer.strategy
        self.model = recoverer.model

    def look(self, expected: Path, observed: Path, phase: str, target_color: str,
             task: str) -> Look:
        from .suite import predicted_failure_type
        from .vlm_recoverer import prompt_fields

        out = self.recoverer.look(expected, observed, prompt_fields(task, phase, target_color))
        calls = len(out.turns)
        cached = sum(1 for t in out.turns if t.get("cached"))
        cost = float(sum(t.get("cost_usd") or 0.0 for t in out.turns))
        s = out.summary
        if s is None:  # no usable answer: the build goes on as if nothing was seen
            return Look(detected=False, failure_type="no_answer", calls=calls,
                        cached_calls=cached, cost_usd=cost, turns=out.turns, error=out.error)
        named = predicted_failure_type(s) if s.failure_type is not None else (
            "unnamed" if s.detected else "none")  # no closed-set question was asked
        return Look(detected=bool(s.detected), failure_type=named,
                    reason=s.reason, plan=list(s.plan), calls=calls, cached_calls=cached,
                    cost_usd=cost, turns=out.turns)


def make_monitor(policy: str, strategy: str | None = None, model: ModelOptions | None = None,
                 sampling: str | None = None):
    """The monitor of a build for ``policy``: the reference recoverer, or the VLM recoverer
    built as for the suites (:func:`.recoverers.make_recoverer`) without verified replanning
    (a build executes the plan and looks again instead) and without the closed-set question
    (nothing in a build grades the named type: a request saved per look)."""
    from .recoverers import make_recoverer

    if sampling is not None and policy != "vlm":
        raise ValueError(f"--sampling applies to --policy vlm only (the {policy} recoverer "
                         "samples nothing)")
    rec = make_recoverer(policy, strategy, model, replan_rounds=0, sampling=sampling,
                         closed_set=False)
    return VLMMonitor(rec) if rec.name == "vlm" else ReferenceMonitor()
