"""Gymnasium environments for the motion tasks: ``recovlm/<Name>-v0``.

One generic :class:`MotionEnv` wraps any registered :class:`~recovlm.tasks.base.MotionTask`:
observations are the task's camera images (a Dict of uint8 boxes), actions are the task's
discrete actions plus ``stop`` (the last index). The reward is the change of the task's main
metric (signed so that higher is better), which makes the env usable for RL while the episode
log keeps the paper's metrics. ``import recovlm`` registers the shipped tasks with Gymnasium
(:mod:`recovlm.tasks.gym_ids`); importing this module also registers any other task, under its
``gym_id`` (``recovlm/<CamelCaseId>-v0`` for a task that sets none).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from recovlm.tasks.gym_ids import ENTRY_POINT, register_gym_ids
from recovlm.tasks.registry import get_task_class, task_ids


class MotionEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, task_id: str, key_visual_elements: bool = True, render_mode: str | None = None,
                 variation: str = "clean"):
        cls = get_task_class(task_id)
        # variation: the scene level (clean | mild | hard), see recovlm.sim.variation
        self.task = cls(key_visual_elements=key_visual_elements, variation=variation)
        self.render_mode = render_mode
        self.action_names = list(cls.protocol.actions) + ["stop"]
        self.action_space = spaces.Discrete(len(self.action_names))
        h, w = self.task.world.height, self.task.world.width
        self.observation_space = spaces.Dict(
            {cam: spaces.Box(0, 255, (h, w, 3), dtype=np.uint8) for cam in cls.cameras})
        self._metric = cls.protocol.metric
        self._last_obs: dict[str, np.ndarray] | None = None

    def _score(self, metrics: dict[str, float]) -> float:
        value = float(metrics.get(self._metric, 0.0))
        return -value if self.task.lower_is_better.get(self._metric, False) else value

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        episode_seed = int(self.np_random.integers(0, 2**31 - 1)) if seed is None else int(seed)
        obs = self.task.reset(episode_seed)
        self._last_obs = obs.images
        metrics = self.task.metrics()
        self._prev = self._score(metrics)
        return obs.images, {"metrics": metrics, "scenario": self.task.scenario, "seed": episode_seed}

    def step(self, action):
        name = self.action_names[int(action)]
        outcome = self.task.step(name)
        obs = self.task.observe()
        self._last_obs = obs.images
        score = self._score(outcome.metrics)
        reward = score - self._prev
        self._prev = score
        terminated = name == "stop"
        truncated = self.task.done and not terminated
        info = {"metrics": outcome.metrics, "action": name, "events": outcome.events,
                "contacts": outcome.contacts}
        return obs.images, float(reward), terminated, truncated, info

    def render(self):
        if self._last_obs is None:
            return None
        return next(iter(self._last_obs.values()))

    def close(self):
        self.task.close()


def _camel(task_id: str) -> str:
    return "".join(part.capitalize() for part in task_id.split("-"))


def gym_id_of(task_id: str) -> str:
    cls = get_task_class(task_id)
    return getattr(cls, "gym_id", None) or f"recovlm/{_camel(task_id)}-v0"


def register_all() -> list[str]:
    """Register ``recovlm/<Name>-v0`` for every task; returns the ids. The shipped tasks are
    already registered on ``import recovlm`` (:mod:`recovlm.tasks.gym_ids`); this adds any
    task registered since."""
    register_gym_ids()
    ids = []
    for tid in task_ids():
        gym_id = gym_id_of(tid)
        if gym_id not in gym.registry:
            gym.register(id=gym_id, entry_point=ENTRY_POINT, kwargs={"task_id": tid},
                         max_episode_steps=get_task_class(tid).protocol.max_steps)
        ids.append(gym_id)
    return ids


GYM_IDS = register_all()
