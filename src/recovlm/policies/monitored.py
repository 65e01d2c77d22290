"""A base policy watched by a monitor; on a detected failure a corrector takes over.

This is the paper's method as its title says: recovering a robot's failures. The base
policy (a VLA over OpenVLA's or openpi's protocol, or :mod:`.scripted`'s reference with
failures injected) acts; every step the monitor looks at what it is about to do:

- ``vlm``: the paper's corrector (a VLM policy, any strategy) is asked what it would do;
  the base policy fails when it moves against the corrector's direction on some axis, or
  holds where the corrector moves, on :data:`PATIENCE` of the last three steps; a base
  policy that raises (it lost sight of the scene) has failed too. Its words are the paper's
  queries, so what it asks holds in the images (the literal answerer reads them);
- ``oscillation``: no model: the base policy's moves reverse direction on an axis
  :data:`REVERSALS` times within :data:`WINDOW` steps, or it holds :data:`PATIENCE` steps in
  a row without stopping (the no-progress detector);
- ``none``: never alarms (the base policy alone, for comparison).

From the alarm on, the corrector acts for the rest of the episode (with ``oscillation``: a
VLM policy when a model is given, else the reference controller). Each step's decision says
what the monitor saw (``info.monitor``), and :meth:`MonitoredPolicy.episode_metrics` adds to
the episode's metrics: ``failure_injected``, ``detection`` (of an injected failure, at or after
its step), ``false_alarm`` (an alarm with no failure yet), ``detection_delay_steps``,
``recovered`` (after the takeover the task's headline metric ends better than it was at the
alarm) and ``model_calls``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from recovlm.policies.base import Decision
from recovlm.tasks.base import MotionTask, Observation
from recovlm.vlm.base import ParseError, VLMError
from recovlm.vlm.options import ModelOptions

MONITORS = ("vlm", "oscillation", "none")
#: disagreements with the VLM among the last PATIENCE + 1 steps before an alarm (so a base
#: policy that oscillates, against the VLM every other step, is caught too); and holds in a
#: row for the oscillation detector
PATIENCE = 2
WINDOW, REVERSALS = 4, 2  # the oscillation detector's window and reversals in it


def direction(task: MotionTask, d: Decision) -> np.ndarray:
    """The signs of a decision's move along x, y, z and yaw (a stop or a hold: zeros)."""
    v = np.zeros(4)
    if d.move_m is not None:
        v[:3] = d.move_m
    if d.yaw_deg is not None:
        v[3] = d.yaw_deg
    for a in d.actions if d.actions is not None else ([d.action] if d.action else []):
        if a in task.effects:
            e = task.effects[a]
            v[:3] += np.asarray(e.translation, float)
            v[3] += e.yaw
    return np.sign(np.round(v, 9))


class VLMMonitor:
    name = "vlm"

    def __init__(self, corrector: Any) -> None:
        self.corrector = corrector
        self.recent: list[bool] = []

    def reset(self) -> None:
        self.recent = []

    def watch(self, task: MotionTask, obs: Observation, base: np.ndarray, held: bool
              ) -> tuple[bool, Decision | None]:
        advice = self.corrector.act(obs)
        want = direction(task, advice)
        against = bool(np.any(want * base < 0))
        stalled = held and bool(np.any(want != 0))
        self.recent = [*self.recent, against or stalled][-(PATIENCE + 1):]
        return sum(self.recent) >= PATIENCE, advice


class OscillationMonitor:
    name = "oscillation"

    def __init__(self) -> None:
        self.moves: list[np.ndarray] = []
        self.holds = 0

    def reset(self) -> None:
        self.moves, self.holds = [], 0

    def watch(self, task: MotionTask, obs: Observation, base: np.ndarray, held: bool
              ) -> tuple[bool, Decision | None]:
        self.holds = self.holds + 1 if held else 0
        self.moves = [*self.moves, base][-WINDOW:]
        reversals = sum(int(np.any(a * b < 0)) for a, b in zip(self.moves, self.moves[1:]))
        return reversals >= REVERSALS or self.holds >= PATIENCE, None


class NoMonitor:
    name = "none"

    def reset(self) -> None:
        pass

    def watch(self, task, obs, base, held) -> tuple[bool, Decision | None]:
        return False, None


class MonitoredPolicy:
    """``base`` watched by ``monitor``; ``corrector`` acts from the first alarm on."""

    def __init__(self, base: Any, monitor: Any, corrector: Any) -> None:
        self.base, self.monitor, self.corrector = base, monitor, corrector
        self.id = base.id
        self.strategy = getattr(corrector, "strategy", None)
        self.model_name = getattr(corrector, "model_name", None)
        self.visual_elements = getattr(corrector, "visual_elements", True)
        self.element_style = getattr(corrector, "element_style", None)
        self.spec = getattr(corrector, "spec", None)
        self.client = getattr(corrector, "client", None)  # for the rate limiter

    def reset(self, task: MotionTask, seed: int) -> None:
        self.task, self.alarm_step = task, None
        for p in (self.base, self.corrector):
            p.reset(task, seed)
        self.monitor.reset()

    def act(self, obs: Observation) -> Decision:
        if self.alarm_step is not None:
            d = self.corrector.act(obs)
            d.info = {**d.info, "monitor": {"in_control": "corrector"}}
            return d
        base_error: dict[str, str] = {}
        try:
            d = self.base.act(obs)
        except Exception as err:  # the base policy broke down (lost sight, a server error)
            if isinstance(self.monitor, NoMonitor) or (isinstance(err, VLMError)
                                                      and not isinstance(err, ParseError)):
                raise  # unwatched; or an outage: the run stops, resumable, as unmonitored
            base_error = {"base_error": f"{type(err).__name__}: {err}"}
            d = Decision(actions=())
            alarm, advice = True, None  # (a VLM error of the base: its outage, raised above)
        else:
            base = direction(self.task, d)
            held = d.action != "stop" and not base.any()
            alarm, advice = self.monitor.watch(self.task, obs, base, held)
        queries = [*d.queries, *(advice.queries if advice is not None else [])]
        if alarm:  # the corrector's move from this step on (the VLM's advice: already asked)
            self.alarm_step = obs.step + 1
            if advice is None:
                advice = self.corrector.act(obs)
                queries += advice.queries
            d = advice
        return Decision(action=d.action, actions=d.actions, move_m=d.move_m, yaw_deg=d.yaw_deg,
                        queries=queries,
                        info={**d.info, "monitor": {
                            "name": self.monitor.name, "alarm": alarm,
                            "in_control": "corrector" if alarm else "base", **base_error}})

    def episode_metrics(self, steps: list[dict[str, Any]], start: dict[str, float]
                        ) -> dict[str, float | None]:
        """The monitor's metrics of an episode (see the module docstring)."""
        fail_at = getattr(self.base, "fail_at", None)  # a scripted base's failure step
        injected = fail_at if fail_at is not None and fail_at <= len(steps) else None
        alarm = self.alarm_step
        metric, higher = self.task.headline()
        rows = [start, *(s["metrics"] for s in steps)]
        recovered = None
        if alarm is not None and metric in rows[-1]:
            before, after = rows[alarm - 1].get(metric), rows[-1][metric]
            recovered = float(after >= 1.0 if metric == "success" else
                              after > before if higher else after < before)
        return {"failure_injected": float(injected is not None),
                "detection": None if injected is None else
                float(alarm is not None and alarm >= injected),
                "false_alarm": float(alarm is not None and (injected is None or alarm < injected)),
                "detection_delay_steps": None if injected is None or alarm is None
                or alarm < injected else float(alarm - injected),
                "recovered": recovered,
                "model_calls": float(sum(len(s["queries"]) for s in steps))}


def check_monitor(monitor: str, model: ModelOptions | None) -> None:
    """``monitor`` is one of :data:`MONITORS`, and ``vlm`` has a model to watch with."""
    if monitor not in MONITORS:
        raise ValueError(f"--monitor must be one of {', '.join(MONITORS)}, got {monitor!r}")
    if monitor == "vlm" and (model is None or model.spec is None):
        raise ValueError("--monitor vlm needs a model to watch with: --vlm BACKEND:MODEL "
                         "(literal: runs offline)")


def watched(base: Any, monitor: str, corrector: Any) -> MonitoredPolicy:
    """``base`` watched by ``monitor`` (vlm | oscillation | none), ``corrector`` taking over
    on a failure (built by :func:`recovlm.policies.factory.make_policy`: the VLM policy of the
    model given, else the reference controller)."""
    watcher = {"vlm": lambda: VLMMonitor(corrector), "oscillation": OscillationMonitor,
               "none": NoMonitor}[monitor]()
    return MonitoredPolicy(base, watcher, corrector)


__all__ = ["MONITORS", "MonitoredPolicy", "OscillationMonitor", "VLMMonitor", "check_monitor",
           "watched"]
