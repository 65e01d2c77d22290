"""Helpers shared by the VLM tests: an instant retry policy that records its waits."""

from __future__ import annotations

import random
from typing import Literal

import numpy as np
import pytest
from pydantic import BaseModel

from recovlm.vlm.retry import RetryPolicy

SECRET = "sk-test-SECRET123"


class Move(BaseModel):
    direction: Literal["up", "down", "left", "right", "forward", "backward"]
    steps: int


class SleepRecorder:
    def __init__(self) -> None:
        self.waits: list[float] = []

    def __call__(self, s: float) -> None:
        self.waits.append(s)


@pytest.fixture
def sleeps() -> SleepRecorder:
    return SleepRecorder()


@pytest.fixture
def fast_retry(sleeps: SleepRecorder) -> RetryPolicy:
    return RetryPolicy(max_attempts=4, max_total_s=60.0, base_delay_s=0.5, max_delay_s=4.0,
                       sleep=sleeps, rng=random.Random(0))


@pytest.fixture
def frame() -> np.ndarray:
    """A 640x480 render-like RGB frame with some structure (so JPEG is not trivial)."""
    rng = np.random.default_rng(0)
    img = np.zeros((480, 640, 3), np.uint8)
    img[:, :, 0] = np.linspace(0, 255, 640, dtype=np.uint8)[None, :]
    img[:, :, 1] = np.linspace(0, 255, 480, dtype=np.uint8)[:, None]
    img[100:200, 300:400] = (255, 0, 0)
    img[:, :, 2] = rng.integers(0, 40, (480, 640), dtype=np.uint8)
    return img
