"""Lego pick-and-place scenes for the task-level suites, with the eight failures made physical.

The table carries a grey baseplate with studs (the structure is built on its stud grid), a
pickup mat with spare bricks and a discard tray. Bricks are 2x2 Duplo-scale bricks (32 mm
square, 19.2 mm tall, four studs) so a Robotiq 2F-85 can hold one and a 640x480 camera shows
its colour and pose; one :class:`~recovlm.skills.state.Slot` is one brick footprint, two studs
of the plate's 16 mm stud pitch, so ``snap_to_slot(pos, PLATE_ORIGIN, SLOT_PITCH, BRICK_H)``
maps a brick centre to its slot.

One compiled model serves every trial: a pool of free bricks whose colours are painted per
trial, parked out of view when unused. A trial is the world right after a pick or a place
(observation) and the world the skill should have produced (reference), rendered from the
same camera. How each failure is produced:

======================== =================================================================
fail_to_pick             the fingers close on nothing above the pickup mat
pick_multiple            the grasped brick has a second one stuck under it (stud weld)
pick_wrong_color         the fingers close on a brick of the wrong colour
pick_multiple_wrong_...  a target brick with a wrong-colour brick stuck under it
fail_to_place            the gripper still holds the brick above the build position
place_wrong_color        a wrong-colour brick is seated at the build position
place_wrong_position     the target brick is seated at the set's wrong slot
collapse                 the target brick is dropped tilted onto its support and physics
                         settles it (it ends knocked over at the build position)
======================== =================================================================

Seeds vary the pickup-mat layout and yaw of the spare bricks, distractor colours on the mat,
the key light, and a small camera offset.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from recovlm import numerics
from recovlm.sim.scene import CameraSpec, add_box, add_camera, add_free_body, base_scene
from recovlm.sim.variation import Distractor, SceneVariation
from recovlm.sim.world import World, down_orientation
from recovlm.skills.state import Slot, snap_to_slot

STUD_PITCH = 0.016
SLOT_PITCH = 2 * STUD_PITCH
BRICK_H = 0.0192
BRICK_HALF = 0.0158  # 0.4 mm play between neighbours, as real bricks have
STUD_R, STUD_H = 0.0048, 0.0034
PLATE_T = 0.006
PLATE_ORIGIN = (0.47, 0.0, PLATE_T)  # bottom-face centre of slot (0, 0, 0)
PLATE_SLOTS_X = (-1, 3)  # inclusive slot ranges the plate covers
PLATE_SLOTS_Y = (-1, 1)
PICKUP_CENTER = (0.42, 0.34)
PICKUP_HALF = (0.11, 0.085)
DISCARD_CENTER = (0.64, 0.34)
POOL_SIZE = 14
PARK = (-1.2, 1.6)  # where unused bricks wait, out of every camera

PALETTE: dict[str, tuple[float, float, float, float]] = {
    "red": (0.85, 0.07, 0.07, 1.0),
    "green": (0.08, 0.62, 0.18, 1.0),
    "blue": (0.08, 0.22, 0.85, 1.0),
    "yellow": (0.95, 0.80, 0.05, 1.0),
    "orange": (0.98, 0.45, 0.02, 1.0),
    "purple": (0.50, 0.12, 0.68, 1.0),
    "white": (0.93, 0.93, 0.93, 1.0),
}
DISTRACTOR_COLORS = ("orange", "purple", "white")

PICK_HOVER_Z = 0.13   # gripper pinch point above the table at the pickup location
PLACE_CLEARANCE = 0.06  # pinch point above the build position's top after a place

# Pick view: from beyond the mat (+x), a little above the hand, so held bricks stand out
# against the empty table near the robot base, above the spare bricks on the mat.
PICK_CAMERA = CameraSpec("pick_view", pos=(0.78, 0.345, 0.235),
                         lookat=(0.42, 0.335, 0.06), fovy=45.0)
PICK_YAW = np.pi / 2  # fingers close along y at the pickup, so the +x camera sees between them
# Place view: from the robot's right, oblique, so slots run left-right and levels up-down.
PLACE_CAMERA = CameraSpec("place_view", pos=(0.52, -0.21, 0.31),
                          lookat=(0.505, 0.0, 0.07), fovy=42.0)
CAMERAS = {"pick": PICK_CAMERA, "place": PLACE_CAMERA}

#: what a varied trial (``mild``/``hard``) adds to each view: objects painted the target
#: brick's colour that are not bricks (a ball, a can), on the table where the camera sees
#: them and clear of every brick (pick: behind the mat, between it and the hand; place:
#: either side of the baseplate). The spare bricks on the mat already share a brick's shape.
#: A colour-only reader takes them for target bricks; "the target brick" stays one thing.
_TARGET = (0.85, 0.07, 0.07, 1.0)  # repainted per trial with the trial's target colour
SUITE_DISTRACTORS: dict[str, tuple[Distractor, ...]] = {
    "pick": (Distractor("pick_ball", "sphere", (0.011,), _TARGET, "colour of the target brick",
                        region=((0.22, 0.29), (0.22, 0.46))),
             Distractor("pick_can", "cylinder", (0.009, 0.012), _TARGET,
                        "colour of the target brick", region=((0.22, 0.29), (0.22, 0.46)))),
    "place": (Distractor("place_ball", "sphere", (0.011,), _TARGET, "colour of the target brick",
                         region=((0.35, 0.40), (-0.04, 0.06))),
              Distractor("place_can", "cylinder", (0.009, 0.012), _TARGET,
                         "colour of the target brick", region=((0.60, 0.65), (-0.04, 0.06)))),
}


def slot_center(slot: Slot) -> np.ndarray:
    """Metric centre of a seated brick at ``slot``."""
    return np.array([PLATE_ORIGIN[0] + slot.x * SLOT_PITCH, PLATE_ORIGIN[1] + slot.y * SLOT_PITCH,
                     PLATE_ORIGIN[2] + (slot.level + 0.5) * BRICK_H])


def snap(pos) -> Slot:
    return snap_to_slot(tuple(float(p) for p in pos), PLATE_ORIGIN, SLOT_PITCH, BRICK_H)


def _add_studs(body: mujoco.MjsBody, prefix: str, nx: int, ny: int, z: float, rgba) -> list:
    geoms = []
    for i in range(nx):
        for j in range(ny):
            g = body.add_geom(name=f"{prefix}_stud{i}_{j}", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                              size=[STUD_R, STUD_H / 2, 0],
                              pos=[(i - (nx - 1) / 2) * STUD_PITCH, (j - (ny - 1) / 2) * STUD_PITCH,
                                   z + STUD_H / 2], rgba=list(rgba))
            g.group = 2
            g.contype = 0  # studs are drawn; bricks rest on the brick boxes
            g.conaffinity = 0
            geoms.append(g)
    return geoms


def build_spec() -> mujoco.MjSpec:
    spec = base_scene()
    wb = spec.worldbody
    # Baseplate with studs.
    nx = PLATE_SLOTS_X[1] - PLATE_SLOTS_X[0] + 1
    ny = PLATE_SLOTS_Y[1] - PLATE_SLOTS_Y[0] + 1
    cx = PLATE_ORIGIN[0] + (PLATE_SLOTS_X[0] + PLATE_SLOTS_X[1]) / 2 * SLOT_PITCH
    cy = PLATE_ORIGIN[1] + (PLATE_SLOTS_Y[0] + PLATE_SLOTS_Y[1]) / 2 * SLOT_PITCH
    plate = wb.add_body(name="baseplate", pos=[cx, cy, PLATE_T / 2])
    grey = (0.55, 0.56, 0.58, 1.0)
    add_box(plate, "baseplate", (nx * SLOT_PITCH / 2, ny * SLOT_PITCH / 2, PLATE_T / 2), (0, 0, 0),
            grey, friction=[1.2, 0.005, 0.0001])
    _add_studs(plate, "baseplate", 2 * nx, 2 * ny, PLATE_T / 2, grey)
    # Pickup mat and discard tray (drawn only; bricks lie on the table).
    mat = wb.add_body(name="pickup_area", pos=[*PICKUP_CENTER, 0.0])
    add_box(mat, "pickup_mat", (*PICKUP_HALF, 0.0005), (0, 0, 0.0005), (0.85, 0.85, 0.80, 1),
            collide=False)
    tray = wb.add_body(name="discard_area", pos=[*DISCARD_CENTER, 0.0])
    add_box(tray, "discard_tray", (0.06, 0.06, 0.0005), (0, 0, 0.0005), (0.2, 0.2, 0.22, 1),
            collide=False)
    for i in range(POOL_SIZE):
        b = add_free_body(spec, f"brick{i}", (PARK[0] + 0.05 * i, PARK[1], -0.7))
        add_box(b, f"brick{i}", (BRICK_HALF, BRICK_HALF, BRICK_H / 2), (0, 0, 0), PALETTE["red"],
                mass=0.012, friction=[1.2, 0.005, 0.0001])
        _add_studs(b, f"brick{i}", 2, 2, BRICK_H / 2, PALETTE["red"])
    for name, (n1, n2) in {"hold": ("gripper/eef", "brick0"), "stack": ("brick0", "brick1")}.items():
        eq = spec.add_equality(name=name, type=mujoco.mjtEq.mjEQ_WELD, name1=n1, name2=n2,
                               objtype=mujoco.mjtObj.mjOBJ_BODY)
        eq.active = False
    for cam in CAMERAS.values():
        add_camera(spec, cam)
    return spec


@dataclass
class BrickPose:
    color: str
    pos: tuple[float, float, float]
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)


@dataclass
class Layout:
    """A whole scene to set up: bricks lying or standing, the hand and what it holds."""

    phase: str
    gripper_pos: tuple[float, float, float]
    held: list[str]  # colours, top (grasped) first
    bricks: list[BrickPose]
    drop: list[int] | None = None  # indices of bricks left to physics (tilted drops)


class LegoWorld:
    """The compiled Lego scene and the operations that lay out one trial.

    With a non-clean ``variation`` (:class:`~recovlm.sim.variation.SceneVariation`) the scene
    gets its textured table and floor; the trial generator applies it per trial."""

    SETTLE_STEPS = 400

    def __init__(self, variation: "SceneVariation | None" = None) -> None:
        spec = build_spec()
        self.variation = variation
        if variation is not None:
            variation.add_to_spec(spec)
        self.world = World(spec)
        if variation is not None:
            variation.bind(self.world)
        m = self.world.model
        self.brick_ids = [m.body(f"brick{i}").id for i in range(POOL_SIZE)]
        self.brick_geoms = [[g for g in range(m.ngeom) if m.geom_bodyid[g] == bid]
                            for bid in self.brick_ids]
        self.eq_hold = m.equality("hold").id
        self.eq_stack = m.equality("stack").id
        self._nominal = {
            "cam_pos": m.cam_pos.copy(), "light_pos": m.light_pos.copy(),
            "light_diffuse": m.light_diffuse.copy(),
            "ambient": m.vis.headlight.ambient.copy(), "head_diffuse": m.vis.headlight.diffuse.copy(),
        }
        self.active: list[tuple[int, str]] = []  # (pool index, colour)

    # ------------------------------------------------------------------ appearance
    def apply_jitter(self, rng: np.random.Generator) -> dict:
        m = self.world.model
        n = self._nominal
        m.cam_pos[:] = n["cam_pos"] + rng.uniform(-0.008, 0.008, n["cam_pos"].shape)
        m.light_pos[:] = n["light_pos"] + rng.uniform(-0.25, 0.25, n["light_pos"].shape)
        k = rng.uniform(0.8, 1.2)
        m.light_diffuse[:] = n["light_diffuse"] * k
        a = rng.uniform(0.9, 1.1)
        m.vis.headlight.ambient[:] = n["ambient"] * a
        return {"camera_offset_m": (m.cam_pos - n["cam_pos"]).round(4).tolist(),
                "light_pos": m.light_pos.round(3).tolist(), "light_gain": round(float(k), 3),
                "ambient_gain": round(float(a), 3)}

    def place_distractors(self, layouts: Sequence[Layout], seed: int, color: str) -> list[dict]:
        """This view's distractors of the target colour ``color`` for the laid-out scene
        (after :meth:`setup`, which parks them); none at clean. They stay clear of the bricks
        of every layout given (a trial's reference and observation), so the same seed puts
        them at one place in both photos."""
        if self.variation is None:
            return []
        names = [d.name for d in SUITE_DISTRACTORS[layouts[0].phase]]
        keepout = [((b.pos[0], b.pos[1]), 0.03) for layout in layouts for b in layout.bricks]
        return self.variation.place_distractors(self.world, seed, keepout, names=names,
                                                rgba={n: PALETTE[color] for n in names})

    def _paint(self, idx: int, color: str) -> None:
        for g in self.brick_geoms[idx]:
            self.world.model.geom_rgba[g] = PALETTE[color]

    # ------------------------------------------------------------------ layout
    def _weld(self, eq: int, b1: int, b2: int) -> None:
        m, d = self.world.model, self.world.data
        m.eq_obj1id[eq], m.eq_obj2id[eq] = b1, b2
        p1, r1 = d.xpos[b1], d.xmat[b1].reshape(3, 3)
        p2, r2 = d.xpos[b2], d.xmat[b2].reshape(3, 3)
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, numerics.matmul(r1.T, r2).reshape(-1))
        m.eq_data[eq, :3] = 0.0
        m.eq_data[eq, 3:6] = numerics.matmul(r1.T, p2 - p1)
        m.eq_data[eq, 6:10] = q
        m.eq_data[eq, 10] = 1.0
        d.eq_active[eq] = 1

    def setup(self, layout: Layout) -> None:
        w = self.world
        w.reset()
        self.active = []
        for i in range(POOL_SIZE):  # park everything
            w.set_free_body_pose(f"brick{i}", (PARK[0] + 0.05 * i, PARK[1], -0.75 + BRICK_H / 2))
        w.teleport_ee(layout.gripper_pos, down_orientation(PICK_YAW if layout.phase == "pick" else 0.0))
        idx = 0
        eef = w.eef_id
        if layout.held:
            top = idx
            self._paint(top, layout.held[0])
            w.set_free_body_pose(f"brick{top}", layout.gripper_pos)
            self.active.append((top, layout.held[0]))
            idx += 1
            for c in layout.held[1:]:  # stuck under the grasped one, stud to tube
                self._paint(idx, c)
                below = np.array(layout.gripper_pos) - [0, 0, BRICK_H * (idx - top)]
                w.set_free_body_pose(f"brick{idx}", below)
                self.active.append((idx, c))
                idx += 1
            self._weld(self.eq_hold, eef, self.brick_ids[top])
            w.held_body = self.brick_ids[top]
            if len(layout.held) > 1:
                self._weld(self.eq_stack, self.brick_ids[top], self.brick_ids[top + 1])
            if len(layout.held) > 2:
                raise ValueError("at most two held bricks")
        for bp in layout.bricks:
            self._paint(idx, bp.color)
            w.set_free_body_pose(f"brick{idx}", bp.pos, bp.quat)
            self.active.append((idx, bp.color))
            idx += 1
        if layout.held:
            w.close_on("brick0")
        else:
            w.set_gripper(closed=layout.phase == "pick", settle_steps=150)
        for _ in range(self.SETTLE_STEPS):
            mujoco.mj_step(w.model, w.data)
        if layout.drop:  # tilted drops need longer to come to rest
            for _ in range(600):
                mujoco.mj_step(w.model, w.data)

    # ------------------------------------------------------------------ measurement
    def measure(self) -> dict:
        """What the physics shows: each brick's pose, tilt, slot, and whether it is held."""
        w = self.world
        m, d = w.model, w.data
        held_bodies = set()
        if d.eq_active[self.eq_hold]:
            held_bodies.add(int(m.eq_obj2id[self.eq_hold]))
            if d.eq_active[self.eq_stack]:
                held_bodies.add(int(m.eq_obj2id[self.eq_stack]))
        touching = self._finger_contacts()
        ee = w.ee_pos()
        out = []
        for idx, color in self.active:
            bid = self.brick_ids[idx]
            pos = d.xpos[bid].copy()
            zaxis = d.xmat[bid].reshape(3, 3)[:, 2]
            tilt = math.degrees(math.acos(min(1.0, abs(float(zaxis[2])))))
            on_plate = (abs(pos[0] - PLATE_ORIGIN[0] - SLOT_PITCH) < 2.6 * SLOT_PITCH
                        and abs(pos[1] - PLATE_ORIGIN[1]) < 1.6 * SLOT_PITCH and pos[2] < 0.12
                        and bid not in held_bodies)
            in_pickup = (abs(pos[0] - PICKUP_CENTER[0]) < PICKUP_HALF[0] + 0.01
                         and abs(pos[1] - PICKUP_CENTER[1]) < PICKUP_HALF[1] + 0.01
                         and pos[2] < 0.03)
            out.append({
                "color": color, "pos": pos.round(5).tolist(), "tilt_deg": round(tilt, 2),
                "held": bid in held_bodies, "finger_contact": bid in touching,
                "near_gripper_m": round(numerics.norm(pos - ee), 4),
                "on_plate": bool(on_plate), "in_pickup": bool(in_pickup),
                "slot": snap(pos).model_dump() if on_plate else None,
            })
        return {"bricks": out, "gripper_pos": ee.round(4).tolist(),
                "gripper_opening": round(w.gripper_opening(), 3)}

    def _finger_contacts(self) -> set[int]:
        m, d = self.world.model, self.world.data
        hits = set()
        for c in d.contact[: d.ncon]:
            b1, b2 = m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]
            for a, b in ((b1, b2), (b2, b1)):
                if "finger" in m.body(a).name or "pad" in m.body(a).name:
                    hits.add(int(b))
        return hits

    def render(self, phase: str, size: tuple[int, int] | None = None) -> np.ndarray:
        return self.world.render(CAMERAS[phase].name, size)

    def close(self) -> None:
        self.world.close()
