"""The simulated world as a :class:`~recovlm.robot.base.Robot`.

``recovlm robot-server --sim TASK`` serves this, so the wire protocol, the client, resume and
the safety limits can be tried and tested without hardware, and a run through the server can
be checked against the in-process run of the same seeds: it makes the same calls on the task
as :meth:`MotionTask.step_actions` does (move, count the step, ``after_step``, and on the last
step ``finish()``), only with the move already turned into metres by the client and cut to the
workspace by the server.
"""

from __future__ import annotations

import threading

import numpy as np

from recovlm import numerics
from recovlm.robot.base import Applied, EpisodeInfo, Move, Pose, RobotError, RobotInfo
from recovlm.tasks.base import MotionTask


class SimRobot:
    """A :class:`MotionTask`'s world behind the Robot protocol. Metrics come from the
    simulator, as in an in-process run."""

    def __init__(self, task: MotionTask, max_translation_m: float = 0.10,
                 max_yaw_deg: float = 30.0) -> None:
        self.task = task
        self.max_translation_m = max_translation_m
        self.max_yaw_deg = max_yaw_deg
        self._started = False
        self._halted = threading.Event()

    def info(self) -> RobotInfo:
        t = self.task
        ws = None if t.workspace is None else (tuple(map(float, t.workspace[0])),
                                               tuple(map(float, t.workspace[1])))
        return RobotInfo(name=f"sim:{t.id}", cameras=list(t.cameras), simulated=True,
                         visual_elements=list(t.visual_elements), switchable_elements=True,
                         task=t.id, workspace=ws, max_translation_m=self.max_translation_m,
                         max_yaw_deg=self.max_yaw_deg)

    def start_episode(self, seed: int, visual_elements: list[str] | None,
                      finish: dict | None = None) -> EpisodeInfo:
        """``finish`` is ignored: the simulated task runs its own ``finish()``."""
        t = self.task
        if visual_elements is not None:
            try:
                t.set_visual_elements(tuple(visual_elements))
            except ValueError as err:
                raise RobotError(str(err)) from None
        t.reset(seed)
        self._started = True
        self._halted.clear()
        return EpisodeInfo(episode_id="", scenario=t.scenario, metrics=t.metrics(),
                           visual_elements=list(t.enabled_elements))

    def observe(self) -> dict[str, np.ndarray]:
        self._need_episode()
        return self.task.observe().images

    def tool_pose(self) -> Pose:
        w = self.task.world
        p = w.ee_pos()
        return Pose(xyz=(float(p[0]), float(p[1]), float(p[2])),
                    yaw_deg=float(np.rad2deg(w.ee_yaw())))

    def apply(self, move: Move) -> Applied:
        self._need_episode()
        t = self.task
        if t.done:
            raise RobotError("the episode is over; start a new one")
        if move.kind == "stop":
            out = t.step("stop")
            return Applied(achieved=list(out.achieved), contacts=list(out.contacts),
                           events=list(out.events), metrics=out.metrics, done=True)
        if move.kind == "hold":
            achieved, contacts = [0.0] * 4, []
        else:  # the calls and arithmetic of MotionTask.step_actions, in the same order
            w = t.world
            yaw0 = w.ee_yaw()
            res = w.move_ee(np.asarray(move.translation_m, float), np.deg2rad(move.yaw_deg))
            dyaw = numerics.wrap_angle(w.ee_yaw() - yaw0)
            achieved, contacts = [*res.achieved.tolist(), dyaw], list(res.contacts)
        events: list[str] = []
        t.step_index += 1
        if move.final:
            t.done = True
            events.extend(t.finish())
        else:
            from recovlm.tasks.base import StepOutcome

            outcome = StepOutcome(move.label or move.kind, 0.0, [0.0] * 4, achieved, contacts,
                                  {}, events)
            t.after_step(outcome)  # a task logs what the move did to the scene here
        return Applied(achieved=achieved, contacts=contacts, events=events,
                       metrics=t.metrics(), done=t.done)

    def halt(self) -> None:
        """A simulated move is short and synchronous: nothing to interrupt; the server
        refuses further moves after a stop."""
        self._halted.set()

    def home(self) -> None:
        self.task.world.reset()

    def close(self) -> None:
        self.task.close()

    def _need_episode(self) -> None:
        if not self._started:
            raise RobotError("no episode started: POST /episodes first")
