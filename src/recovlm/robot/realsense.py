"""Intel RealSense colour cameras through ``pyrealsense2`` (extra ``[kinova]``).

As the paper's release reads them (``motion_level/realsense_color.py``): one pipeline per
camera, chosen by serial number, a colour stream in BGR, and the newest of several frames
taken for each observation (the first frames after a move are stale or still adjusting their
exposure). The frame goes out as RGB. Not run on hardware here: tested against a fake of the
``pyrealsense2`` calls (``tests/robot/fake_vendor.py``).
"""

from __future__ import annotations

import importlib
from typing import Any

import numpy as np
from pydantic import BaseModel, Field

from recovlm.robot.base import RobotError

INSTALL_HINT = "pip install 'recovlm[kinova]' (it brings pyrealsense2, Intel's RealSense SDK)"


def import_realsense() -> Any:
    """``pyrealsense2``, or a one-line error saying how to install it."""
    try:
        return importlib.import_module("pyrealsense2")
    except ImportError:
        raise RobotError(f"RealSense cameras need pyrealsense2: {INSTALL_HINT}") from None


class CameraConfig(BaseModel):
    """One camera of the setup. ``name`` is what the task spec calls it (``top``, ``side``)."""

    serial: str = Field(min_length=1)
    width: int = Field(640, gt=0)
    height: int = Field(480, gt=0)
    fps: int = Field(30, gt=0)
    #: frames read per observation; the last one is kept (the release reads 30)
    frames_per_read: int = Field(30, ge=1)
    timeout_ms: int = Field(5000, gt=0)
    #: (left, top, right, bottom) pixels to keep, as the release crops its top view
    crop: tuple[int, int, int, int] | None = None


class RealSenseCamera:
    """One colour camera; ``read()`` returns an RGB uint8 image."""

    def __init__(self, name: str, config: CameraConfig, rs: Any | None = None) -> None:
        self.name = name
        self.config = config
        self.rs = rs if rs is not None else import_realsense()
        self.pipeline: Any = None

    def start(self) -> None:
        rs, c = self.rs, self.config
        pipeline = rs.pipeline()
        cfg = rs.config()
        cfg.enable_device(c.serial)
        cfg.enable_stream(rs.stream.color, c.width, c.height, rs.format.bgr8, c.fps)
        try:
            pipeline.start(cfg)
        except RuntimeError as err:  # no such device, or it is busy in another process
            raise RobotError(f"camera {self.name!r} (RealSense serial {c.serial}) did not "
                             f"start: {err}") from None
        self.pipeline = pipeline

    def read(self) -> np.ndarray:
        if self.pipeline is None:
            raise RobotError(f"camera {self.name!r} is not started")
        c = self.config
        image = None
        for _ in range(c.frames_per_read):
            try:
                frames = self.pipeline.wait_for_frames(c.timeout_ms)
            except RuntimeError as err:  # "Frame didn't arrive within 5000"
                raise RobotError(f"camera {self.name!r} (serial {c.serial}) sent no frame: "
                                 f"{err}") from None
            color = frames.get_color_frame()
            if not color:
                continue
            image = np.asanyarray(color.get_data())
        if image is None:
            raise RobotError(f"camera {self.name!r} (serial {c.serial}) sent frames without "
                             f"colour in {c.frames_per_read} tries")
        if image.ndim != 3 or image.shape[2] != 3:
            raise RobotError(f"camera {self.name!r} sent a {image.shape} frame, not colour")
        rgb = np.ascontiguousarray(image[:, :, ::-1], dtype=np.uint8)
        if c.crop is not None:
            left, top, right, bottom = c.crop
            rgb = np.ascontiguousarray(rgb[top:bottom, left:right])
        return rgb

    def stop(self) -> None:
        if self.pipeline is not None:
            try:
                self.pipeline.stop()
            finally:
                self.pipeline = None
