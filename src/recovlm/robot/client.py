"""The robot server's client, and :class:`RobotEpisode`: a task run on a remote robot.

:class:`RobotClient` speaks the wire protocol of :mod:`recovlm.robot.server` with httpx. A
request that fails in transport (refused, reset, timed out) is sent again, the same bytes and
the same ``step_id``, a few times with a growing pause; then :class:`RobotConnectionError`
ends the run. A request has a total deadline (``timeout`` seconds for the whole answer, so
a server that trickles a byte at a time cannot hold the run: a socket's read timeout
restarts with every byte). An answer the server gives (a 4xx or 5xx with its reason) is not
retried: it is the robot saying no.

:class:`RobotEpisode` gives the episode loop of :mod:`recovlm.eval.runner` what it expects of
a task (``reset``, ``observe``, ``step``, ``step_actions``, ``move_continuous``,
``metrics``...), built from a :class:`~recovlm.spec.TaskSpec` and a client. It is where a
decision in action names becomes a relative Cartesian move: the spec's effects times the step
size of this step (shrinking by the protocol's factor), exactly as the simulator computes it,
so a run through the server logs the same episodes as one in process. It counts the step
budget and marks the last step ``final``, and it cuts every move at the spec's
``workspace`` box (as the simulator cuts at its task's box, with the same event), whatever
box the server holds.
"""

from __future__ import annotations

import base64
import io
import time
import uuid
from typing import Any, Callable

import httpx
import numpy as np
from PIL import Image
from pydantic import ValidationError

from recovlm.robot.base import (PROTOCOL_VERSION, EpisodeInfo, Move, Pose, RobotConnectionError,
                                RobotError, RobotInfo, StepRequest, StepResult)
from recovlm.robot.server import limit_to_workspace
from recovlm.spec import TaskSpec
from recovlm.tasks.base import Observation, StepOutcome
from recovlm.vlm.http import capped_transport
from recovlm.vlm.retry import DeadlineExceeded, with_deadline
from recovlm.vlm.urls import URLError, check_url

#: the largest answer the client reads from a robot server (its images included)
MAX_ANSWER_BYTES = 64 * 1024 * 1024
#: pauses (seconds) between transport retries of one request
RETRY_PAUSES = (0.2, 0.5, 1.0)
_TRANSPORT_ERRORS = (httpx.TransportError, DeadlineExceeded)


def decode_image(entry: dict[str, str]) -> np.ndarray:
    try:
        raw = base64.b64decode(entry["data"], validate=True)
        return np.asarray(Image.open(io.BytesIO(raw)).convert("RGB"))
    except (KeyError, TypeError, ValueError, OSError, Image.DecompressionBombError) as err:
        raise RobotError(f"the robot sent an image that does not decode: {err}") from None


def _answer(model: Any, data: Any, what: str) -> Any:
    """The server's answer as ``model``, or one :class:`RobotError` line saying what is wrong
    with it (a hostile or broken server never becomes a traceback or a result)."""
    try:
        return model.model_validate(data)
    except ValidationError as err:
        first = err.errors()[0]
        loc = ".".join(str(p) for p in first["loc"]) or "answer"
        raise RobotError(f"robot server {what}: the answer is not a {model.__name__} "
                         f"({loc}: {first['msg']})") from None


class RobotClient:
    """``RobotClient("http://127.0.0.1:8765")``; see the module docstring."""

    def __init__(self, url: str, timeout: float = 60.0,
                 retry_pauses: tuple[float, ...] = RETRY_PAUSES) -> None:
        try:
            check_url(url, "--robot")
        except URLError as err:
            raise RobotError(str(err)) from None
        if not (isinstance(timeout, (int, float)) and 0 < timeout < float("inf")):
            raise RobotError(f"robot client timeout {timeout!r}: a finite number of seconds")
        self.url = url.rstrip("/")
        self.retry_pauses = tuple(retry_pauses)
        self.timeout = float(timeout)
        # answers capped before anything decodes them (a few camera images are megabytes)
        self._http = httpx.Client(base_url=self.url, timeout=timeout,
                                  transport=capped_transport(httpx, MAX_ANSWER_BYTES))

    def close(self) -> None:
        self._http.close()

    # ------------------------------------------------------------------ requests
    def _request(self, method: str, path: str, json: Any = None,
                 params: dict[str, str] | None = None) -> Any:
        last: Exception | None = None
        for attempt in range(len(self.retry_pauses) + 1):
            if attempt:
                time.sleep(self.retry_pauses[attempt - 1])
            try:
                resp = with_deadline(lambda: self._http.request(method, path, json=json,
                                                                params=params), self.timeout)
            except _TRANSPORT_ERRORS as err:
                last = err
                continue
            if resp.status_code >= 400:
                try:
                    why = resp.json().get("error", resp.text)
                except ValueError:
                    why = resp.text[:200]
                raise RobotError(f"robot server {method} {path}: {resp.status_code}: {why}")
            try:
                return resp.json()
            except ValueError:
                raise RobotError(f"robot server {method} {path}: the answer is not JSON") from None
        raise RobotConnectionError(
            f"robot server at {self.url} unreachable ({type(last).__name__}: {last}) after "
            f"{len(self.retry_pauses) + 1} tries; the episode in flight is not logged: start "
            "the server again and rerun with --resume")

    def info(self) -> RobotInfo:
        info = _answer(RobotInfo, self._request("GET", "/info"), "GET /info")
        if info.protocol != PROTOCOL_VERSION:
            raise RobotError(f"robot server speaks protocol {info.protocol}, this client "
                             f"{PROTOCOL_VERSION}: use the same recovlm version on both sides")
        return info

    def start_episode(self, seed: int, visual_elements: list[str] | None = None,
                      finish: dict[str, Any] | None = None) -> EpisodeInfo:
        return _answer(EpisodeInfo, self._request(
            "POST", "/episodes", {"seed": int(seed), "visual_elements": visual_elements,
                                  "finish": finish}), "POST /episodes")

    def observe(self, episode_id: str) -> dict[str, np.ndarray]:
        data = self._request("GET", "/observe", params={"episode_id": episode_id})
        images = data.get("images") if isinstance(data, dict) else None
        if not isinstance(images, dict) or not all(isinstance(e, dict) for e in images.values()):
            raise RobotError("robot server GET /observe: the answer has no images "
                             "({camera: {format, data}})")
        return {str(cam): decode_image(entry) for cam, entry in images.items()}

    def step(self, episode_id: str, index: int, move: Move,
             step_id: str | None = None) -> StepResult:
        """One step; the id is made once here, so every retry of it carries the same one."""
        req = StepRequest(episode_id=episode_id, step_id=step_id or uuid.uuid4().hex,
                          index=index, move=move)
        return _answer(StepResult, self._request("POST", "/step", req.model_dump(mode="json")),
                       "POST /step")

    def pose(self) -> Pose:
        return _answer(Pose, self._request("GET", "/pose"), "GET /pose")

    def stop(self) -> None:
        self._request("POST", "/stop")

    def resume(self) -> None:
        """Release a stop (``POST /resume``): the operator has checked the arm."""
        self._request("POST", "/resume")

    def home(self) -> None:
        self._request("POST", "/home")


class RobotEpisode:
    """A task whose world is a remote robot; the episode loop's view of it. Needs no
    simulator on this side: only the spec."""

    def __init__(self, spec: TaskSpec, client: RobotClient,
                 key_visual_elements: "bool | tuple[str, ...]" = True) -> None:
        self.client = client
        self.robot = client.info()
        missing = [c for c in spec.cameras if c not in self.robot.cameras]
        if missing:
            raise RobotError(f"task {spec.id} needs cameras {missing}; the robot at "
                             f"{client.url} has {self.robot.cameras}")
        self.task_spec = spec
        self.set_visual_elements(key_visual_elements)
        self.step_index = 0
        self.done = False
        self.seed: int | None = None
        self.scenario: dict[str, Any] = {}
        self._metrics: dict[str, float] = {}
        self._episode_id: str | None = None
        self._obs: Observation | None = None  # this step's observation, fetched once
        #: called with the seed before each episode (a real robot: the operator sets the scene)
        self.before_episode: Callable[[int], Any] | None = None

    # the MotionTask face the runner and the policies read
    id = property(lambda self: self.task_spec.id)
    title = property(lambda self: self.task_spec.title)
    cameras = property(lambda self: self.task_spec.cameras)
    protocol = property(lambda self: self.task_spec.protocol)
    effects = property(lambda self: self.task_spec.effects)
    visual_elements = property(lambda self: self.task_spec.visual_elements)
    scene_elements = property(lambda self: self.task_spec.scene_elements)
    lower_is_better = property(lambda self: self.task_spec.lower_is_better)
    ceiling = property(lambda self: self.task_spec.ceiling)
    enabled_elements = property(lambda self: self.task_spec.shown_elements)

    def set_visual_elements(self, enabled: "bool | tuple[str, ...]") -> None:
        spec = self.task_spec.with_elements(enabled)
        wanted = set(spec.shown_elements)
        if not self.robot.switchable_elements and not wanted <= set(self.robot.visual_elements):
            raise RobotError(f"task {spec.id} needs key visual elements {sorted(wanted)}; the "
                             f"robot reports {self.robot.visual_elements} (put them in the "
                             "scene and start the server with --elements)")
        self.task_spec = spec

    def movable_axes(self) -> np.ndarray:
        return self.task_spec.movable_axes()

    def description(self) -> dict[str, str]:
        return self.task_spec.description()

    # ------------------------------------------------------------------ episode
    def reset(self, seed: int) -> Observation:
        self.seed = int(seed)
        self.step_index = 0
        self.done = False
        if self.before_episode is not None:
            self.before_episode(self.seed)
        want = (list(self.task_spec.shown_elements) if self.robot.switchable_elements else None)
        info = self.client.start_episode(self.seed, want,
                                         self.task_spec.finish.model_dump())
        self._episode_id = info.episode_id
        self.scenario = {**info.scenario, "robot": self.robot.name}
        self._obs = None
        self._metrics = self._measured(dict(info.metrics))
        return self.observe()

    def _measured(self, metrics: dict[str, float]) -> dict[str, float]:
        """The robot's metrics; where it has none (a real arm), the ones the task's
        reference perception reads from this step's images (``metrics_source``)."""
        if metrics:  # the simulator measures them, as in process
            return metrics
        from recovlm.robot.metrics import image_metrics

        measured = image_metrics(self.task_spec.perception, self.observe().images)
        self.scenario["metrics_source"] = "images" if measured else "none (recovlm grade)"
        return measured

    def observe(self) -> Observation:
        if self._episode_id is None:
            raise RuntimeError("observe() before reset()")
        if self._obs is not None and self._obs.step == self.step_index:
            return self._obs
        images = self.client.observe(self._episode_id)
        p = self.task_spec.protocol
        self._obs = Observation(images={c: images[c] for c in self.task_spec.cameras},
                                step=self.step_index, step_size=p.step_at(self.step_index),
                                step_unit=p.step_unit, actions=p.actions, task_id=self.id,
                                key_visual_elements=self.task_spec.shown_elements)
        return self._obs

    def metrics(self) -> dict[str, float]:
        """The robot's metrics where it measures them (the simulator); ``{}`` on a real arm
        (see ``recovlm grade``)."""
        return dict(self._metrics)

    def step(self, action: str) -> StepOutcome:
        if action != "stop":
            return self.step_actions((action,))
        self._check_open()
        res = self._send(Move(kind="stop", label="stop"))
        self.done = True
        self._obs = None  # the scene after the stop (and the task's finish) is new
        self._metrics = self._measured(dict(res.metrics))
        return StepOutcome("stop", 0.0, [0.0] * 4, list(res.achieved), list(res.contacts),
                           dict(self._metrics), list(res.events))

    def step_actions(self, actions: "tuple[str, ...] | list[str]") -> StepOutcome:
        """Several actions as one step, each by this step's size; none is a step with no
        move (the paper's all-aligned answer), which still uses one step of the budget."""
        self._check_open()
        actions = tuple(actions)
        p = self.task_spec.protocol
        size = p.step_at(self.step_index)
        move, yaw = self.task_spec.move_for(actions, self.step_index)
        dyaw = 0.0  # the log's convention (the simulator's): requested yaw in radians
        if p.step_unit == "deg":
            for a in actions:
                dyaw += np.deg2rad(size) * self.task_spec.effects[a].yaw
        requested = [*move, float(dyaw)]
        kind = "move" if actions else "hold"
        label = "+".join(actions) or "hold"
        return self._made_step(label, size, requested,
                               Move(kind=kind, translation_m=move, yaw_deg=yaw, label=label))

    def move_continuous(self, delta_xyz, delta_yaw_deg: float = 0.0) -> StepOutcome:
        """A free-form move (``original`` strategy, OpenVLA), clipped per axis to this step's
        size and to the axes the task moves along, as in the simulator."""
        self._check_open()
        p = self.task_spec.protocol
        size = p.step_at(self.step_index)
        if p.step_unit == "deg":
            delta, dyaw = np.zeros(3), float(np.clip(delta_yaw_deg, -size, size))
        else:
            delta = np.clip(np.asarray(delta_xyz, float), -size, size) * self.movable_axes()
            dyaw = 0.0
        move = Move(kind="move", translation_m=tuple(float(v) for v in delta), yaw_deg=dyaw,
                    label="move")
        return self._made_step("move", size, [*delta.tolist(), dyaw], move)

    def close(self) -> None:
        self.client.close()

    # ------------------------------------------------------------------ helpers
    def _check_open(self) -> None:
        if self._episode_id is None:
            raise RuntimeError("step before reset()")
        if self.done:
            raise RuntimeError("episode is over; call reset()")

    def _inside_workspace(self, move: Move) -> tuple[Move, list[str]]:
        """The move cut at the spec's workspace box, and the cut's event (none if inside)."""
        box = self.task_spec.workspace
        if box is None or move.kind != "move" or not any(move.translation_m):
            return move, []
        here = np.asarray(self.client.pose().xyz, float)
        cut, events = limit_to_workspace(here, np.asarray(move.translation_m, float), box)
        if not events:
            return move, []
        return move.model_copy(update={"translation_m": tuple(float(v) for v in cut)}), events

    def _send(self, move: Move) -> StepResult:
        res = self.client.step(self._episode_id, self.step_index, move)
        if res.replayed:  # the log says a request was retried (it moved once)
            res.events.append("the robot answered a retried request from its record")
        return res

    def _made_step(self, label: str, size: float, requested: list[float],
                   move: Move) -> StepOutcome:
        final = self.step_index + 1 >= self.task_spec.protocol.max_steps
        move, cut = self._inside_workspace(move)
        res = self._send(move.model_copy(update={"final": final}))
        res.events[:0] = [e for e in cut if e not in res.events]
        self.step_index += 1
        self.done = final or res.done
        self._metrics = self._measured(dict(res.metrics))
        return StepOutcome(label, size, requested, list(res.achieved), list(res.contacts),
                           dict(self._metrics), list(res.events))
