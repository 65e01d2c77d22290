"""The shared scene: a table with the arm mounted on it, lights, and helpers to add things.

Tasks start from :func:`base_scene` and add their objects, markers and cameras with the small
helpers here, so every task lives in the same world and differs only in what it places.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from recovlm import numerics
from recovlm.sim.robot import build_robot_spec

TABLE_TOP_Z = 0.0
TABLE_HALF = (0.55, 0.6, 0.02)
TABLE_CENTER_X = 0.45
VISUAL_GROUP = 2  # scene geoms that render; robot collision meshes are hidden in group 3
IMAGE_WIDTH, IMAGE_HEIGHT = 640, 480

RED = (0.9, 0.05, 0.05, 1.0)
GREEN = (0.1, 0.75, 0.2, 1.0)
BLUE = (0.1, 0.2, 0.9, 1.0)


@dataclass(frozen=True)
class CameraSpec:
    """A fixed camera: where it is, what it looks at, which way is up in the image."""

    name: str
    pos: Sequence[float]
    lookat: Sequence[float]
    up: Sequence[float] = (0.0, 0.0, 1.0)
    fovy: float = 45.0


def camera_xyaxes(cam: CameraSpec) -> np.ndarray:
    """MuJoCo's camera frame: x to the image right, y to the image top, looking along -z."""
    forward = np.asarray(cam.lookat, float) - np.asarray(cam.pos, float)
    forward /= numerics.norm(forward)
    up = np.asarray(cam.up, float)
    right = np.cross(forward, up)
    if numerics.norm(right) < 1e-9:
        raise ValueError(f"camera {cam.name}: up vector is parallel to the view direction")
    right /= numerics.norm(right)
    true_up = np.cross(right, forward)
    return np.concatenate([right, true_up])


def base_scene(shadows: bool = False) -> mujoco.MjSpec:
    """Table, floor, lights, and the Kinova Gen3 with its gripper at the table's near edge."""
    spec = build_robot_spec()  # the scene grows around the arm: no attach, names stay as shipped
    spec.modelname = "recovlm"
    spec.compiler.degree = False
    spec.option.timestep = 0.002
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.noslip_iterations = 3
    spec.visual.global_.offwidth = IMAGE_WIDTH
    spec.visual.global_.offheight = IMAGE_HEIGHT
    spec.visual.quality.shadowsize = 4096 if shadows else 0
    spec.visual.headlight.ambient = np.array([0.35, 0.35, 0.35])
    spec.visual.headlight.diffuse = np.array([0.45, 0.45, 0.45])

    world = spec.worldbody
    floor = world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE,
                           size=[3, 3, 0.1], pos=[0, 0, -0.75], rgba=[0.55, 0.57, 0.6, 1])
    floor.group = VISUAL_GROUP
    table = world.add_body(name="table", pos=[TABLE_CENTER_X, 0, TABLE_TOP_Z - TABLE_HALF[2]])
    top = table.add_geom(name="table_top", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(TABLE_HALF),
                         rgba=[0.78, 0.7, 0.58, 1], friction=[1.0, 0.005, 0.0001])
    top.group = VISUAL_GROUP
    light = world.add_light(name="key_light", pos=[0.6, -0.3, 1.6], dir=[-0.1, 0.15, -1])
    light.castshadow = shadows
    light.diffuse = np.array([0.55, 0.55, 0.55])
    return spec


def add_camera(spec: mujoco.MjSpec, cam: CameraSpec) -> None:
    spec.worldbody.add_camera(name=cam.name, pos=list(cam.pos), xyaxes=list(camera_xyaxes(cam)),
                              fovy=cam.fovy)


def add_box(parent: mujoco.MjsBody, name: str, size, pos, rgba, collide: bool = True,
            **kwargs) -> mujoco.MjsGeom:
    """A box geom in the visible group; without collision it is only a painted marker."""
    geom = parent.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, size=list(size),
                           pos=list(pos), rgba=list(rgba), **kwargs)
    geom.group = VISUAL_GROUP
    if not collide:
        geom.contype = 0
        geom.conaffinity = 0
    return geom


def add_free_body(spec: mujoco.MjSpec, name: str, pos, quat=(1, 0, 0, 0)) -> mujoco.MjsBody:
    body = spec.worldbody.add_body(name=name, pos=list(pos), quat=list(quat))
    body.add_freejoint(name=f"{name}_free")
    return body
