"""Scene variation levels ``clean | mild | hard``: the same task under other light, another
camera placement, textured surfaces, distractors and a worse sensor, seeded from the episode.

Why: the paper ran on a real robot, where light, camera placement and clutter change between
trials; a clean simulated scene lets a policy that only matches colours look as good as one
that understands the scene. ``clean`` is the paper's protocol and today's scenes, bit for bit:
at ``clean`` nothing here touches the model, the renderer or the images.

What varies (:class:`LevelSpec` holds each level's ranges; :data:`LEVEL_SPECS` the values):

* **light**: the key light's direction (tilted about the point it lights on the table),
  colour (per channel tint) and intensity, and the headlight's ambient level;
* **camera**: every camera's position (a share of its distance to the table centre) and
  angle (small rotations about its own axes), bounded so that each action's image direction
  keeps its sign and a target stays in view: the words "up moves towards the top of the
  image" stay true;
* **surfaces**: the table and the floor get a pattern (planks, checkered tiles or a mottled
  grid) and a tint, drawn once per episode. The patterns are made of painted boxes whose
  sizes, places and colours are set per episode, not of textures: a texture lookup made every
  frame 20-25% slower on the CPU renderer, a box costs what the plain table costs;
* **distractors**: objects that share a key element's colour *or* its shape, never both (a
  red disc near a red square, an orange square, a second bottle outside the detector box), so
  every sentence a prompt says about the key elements stays true (:class:`Distractor`);
* **sensor**: Gaussian blur, pixel noise and JPEG compression of every camera frame, applied
  to the raw frame before any overlay (a detector draws its box on what the camera saw).

Object sizes vary only where no prompt states them (distractors, the rotation block); a size
a prompt states ("the water bottle is 4 cm wide") never changes. Everything is drawn from
seeds derived from the episode seed and the level, so the same seed gives the same scene, and
the task's own random stream (start poses) is the one ``clean`` draws: a level changes the
look of an episode, not its start. Each episode's scenario records what varied.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Literal

import cv2
import mujoco
import numpy as np
from pydantic import BaseModel, ConfigDict

from recovlm import numerics

__all__ = ["LEVELS", "LEVEL_SPECS", "Distractor", "LevelSpec", "SceneVariation",
           "VariationLevel", "check_level"]

VariationLevel = Literal["clean", "mild", "hard"]
LEVELS: tuple[str, ...] = ("clean", "mild", "hard")
#: salt of each level's seed stream, so levels draw independent scenes from one episode seed
_SALT = {"clean": 0, "mild": 0x6D696C64, "hard": 0x68617264}
# Each painted box is one more draw call: on the CPU renderer about 0.1 ms a box, so the
# patterns stay coarse (a 200-box table cost 18% of a frame; these cost a few per cent)
TABLE_TILES = 20  # painted boxes a table pattern may use (a 5 x 4 grid at most)
FLOOR_TILES = 4   # and the floor (2 x 2)
NOISE_FIELDS, NOISE_PAD = 4, 32  # sensor noise: fields drawn per episode, offsets per frame
#: geoms of the shared scene (:func:`recovlm.sim.scene.base_scene`) that get a pattern: the
#: geom itself keeps colliding but is no longer drawn (group 3); boxes drawn in its place
SURFACES = ("table_top", "floor")
HIDDEN_GROUP = 3
SURFACE_GROUP = DISTRACTOR_GROUP = 2  # drawn, like the scene's own visual geoms


def check_level(level: str | None) -> str:
    """The level, or a clear error naming the valid ones (``None`` is ``clean``)."""
    if level is None:
        return "clean"
    if level not in LEVELS:
        raise ValueError(f"unknown variation level {level!r}; choose one of {', '.join(LEVELS)}")
    return str(level)


class LevelSpec(BaseModel):
    """The ranges one level draws from (each value is a bound of a uniform draw)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    light_tilt_deg: float  # the key light's direction turns by up to this
    light_gain: tuple[float, float]  # intensity factor of the key light
    light_tint: float  # colour temperature: red up and blue down (or the reverse) by this
    ambient_gain: tuple[float, float]  # headlight ambient factor
    camera_shift: float  # camera moves up to this share of its distance to the table centre
    camera_tilt_deg: float  # and turns up to this about each of its axes
    texture_contrast: float  # 0: flat colour; pattern tones span 1 - this .. 1
    surface_tint: float  # table and floor: warmer/cooler and lighter/darker by up to this
    distractors: tuple[int, int]  # how many distractors are placed (inclusive range)
    #: how many of them are always drawn from the distractors that share a key element's
    #: colour (0: every distractor of the level is one pool, as ``hard`` draws)
    colour_sharers: int = 0
    distractor_scale: tuple[float, float]  # their size factor
    object_scale: float  # size factor 1 +- this for task objects whose size no prompt states
    blur_sigma: tuple[float, float]  # Gaussian blur (pixels); 0 is none
    noise_sigma: float  # pixel noise standard deviation (0..255 scale)
    jpeg_quality: tuple[int, int]  # JPEG quality range (100: no compression step)


LEVEL_SPECS: dict[str, LevelSpec] = {
    "mild": LevelSpec(light_tilt_deg=15.0, light_gain=(0.8, 1.15), light_tint=0.06,
                      ambient_gain=(0.85, 1.1), camera_shift=0.01, camera_tilt_deg=1.0,
                      texture_contrast=0.12, surface_tint=0.06, distractors=(1, 2),
                      colour_sharers=1, distractor_scale=(0.8, 1.0), object_scale=0.05, blur_sigma=(0.0, 0.6),
                      noise_sigma=2.0, jpeg_quality=(75, 92)),
    "hard": LevelSpec(light_tilt_deg=30.0, light_gain=(0.6, 1.3), light_tint=0.15,
                      ambient_gain=(0.65, 1.2), camera_shift=0.025, camera_tilt_deg=2.5,
                      texture_contrast=0.3, surface_tint=0.12, distractors=(3, 4),
                      distractor_scale=(0.9, 1.3), object_scale=0.12, blur_sigma=(0.5, 1.2),
                      noise_sigma=5.0, jpeg_quality=(40, 65)),
}


@dataclass(frozen=True)
class Distractor:
    """An object placed at ``mild``/``hard`` that shares one trait with a key element.

    ``shares`` says which, in words, for the log and the docs (e.g. "colour of the red
    square"); it must never share both the colour and the shape of an element a prompt names
    (then "the red square" would no longer name one thing). ``size`` is MuJoCo's half sizes.
    The object sits on a surface at one of the heights ``z`` (table top 0), somewhere in the
    box ``region`` ((x lo, x hi), (y lo, y hi)) and away from the task's keep-out circles.
    ``collide`` makes it a physical obstacle; by default it is visual only.
    """

    name: str
    shape: Literal["box", "cylinder", "sphere"]
    size: tuple[float, ...]
    rgba: tuple[float, float, float, float]
    shares: str
    levels: tuple[str, ...] = ("mild", "hard")
    region: tuple[tuple[float, float], tuple[float, float]] = ((0.3, 0.7), (-0.3, 0.3))
    z: tuple[float, ...] = (0.0,)
    collide: bool = False
    flat: bool = False  # a patch lying on the surface (drawn just above it)

    @property
    def shares_colour(self) -> bool:
        """Whether it shares a key element's colour (and so a colour-only reader would take
        it for that element): ``shares`` says "colour of ..."."""
        return self.shares.startswith("colour of")

    @property
    def half_height(self) -> float:
        if self.shape == "box":
            return self.size[2] if len(self.size) > 2 else 0.0005
        return self.size[1] if self.shape == "cylinder" else self.size[0]


_GEOM = {"box": mujoco.mjtGeom.mjGEOM_BOX, "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
         "sphere": mujoco.mjtGeom.mjGEOM_SPHERE}
PARK_Z = -2.0  # unused distractors wait under the floor, out of every camera
_IMREAD_RGB = getattr(cv2, "IMREAD_COLOR_RGB", None)  # OpenCV 4.10+


def _pad(size: Sequence[float]) -> list[float]:
    return [*size, *([0.0] * (3 - len(size)))]


class SceneVariation:
    """One task's variation machinery: built into its spec once, applied once per episode.

    Use: ``add_to_spec(spec)`` before the spec compiles, ``bind(world)`` after, then per
    episode ``apply(world, seed)`` (light, camera, textures, object sizes) before the task
    places its objects, ``place_distractors(world, seed, keepout)`` after, and ``sensor(...)``
    on every frame. At ``clean`` every method returns at once and changes nothing.
    """

    def __init__(self, level: str | None = "clean", distractors: Sequence[Distractor] = (),
                 scaled: Sequence[str] = (), table_tiles: int = TABLE_TILES):
        self.level = check_level(level)
        self.spec = LEVEL_SPECS.get(self.level)
        for d in distractors:
            bad = set(d.levels) - {"mild", "hard"}
            if bad:
                raise ValueError(f"distractor {d.name}: levels {sorted(bad)} (only mild, hard)")
        self.distractors = tuple(d for d in distractors if self.level in d.levels)
        self.scaled = tuple(scaled)  # geoms whose size may vary (no prompt states it)
        self.tile_counts = {"table_top": int(table_tiles), "floor": FLOOR_TILES}
        self._bound = False

    @property
    def active(self) -> bool:
        return self.level != "clean"

    # ----------------------------------------------------------------- build
    def add_to_spec(self, spec: mujoco.MjSpec) -> None:
        """Textured materials for the table and floor, and this level's distractor bodies."""
        if not self.active:
            return
        for name in SURFACES:
            geom = spec.geom(name)
            if geom is None:
                continue
            parent = geom.parent
            half = np.array(geom.size, float) if name != "floor" else np.array([3.0, 3.0, 0.0])
            thick = 0.02 if name == "floor" else 2 * half[2]
            top = np.array(geom.pos, float) + [0.0, 0.0, half[2] if name != "floor" else 0.0]
            # the boxes fill the surface's whole box edge to edge (no grout box below them:
            # each pixel is drawn once, as with the plain surface)
            count = self.tile_counts[name]
            for i in range(count):
                tile = parent.add_geom(name=f"var_{name}_tile{i}", type=mujoco.mjtGeom.mjGEOM_BOX,
                                       size=[half[0], half[1], thick / 2],
                                       pos=list(top - [0.0, 0.0, thick / 2]), rgba=list(geom.rgba))
                tile.group, tile.contype, tile.conaffinity = SURFACE_GROUP, 0, 0
            geom.group = HIDDEN_GROUP
        for d in self.distractors:
            body = spec.worldbody.add_body(name=f"distractor_{d.name}", pos=[0, 0, PARK_Z],
                                           mocap=True)
            g = body.add_geom(name=f"distractor_{d.name}", type=_GEOM[d.shape],
                              size=_pad(d.size), rgba=list(d.rgba))
            g.group = HIDDEN_GROUP  # until place_distractors puts it somewhere
            if not d.collide:
                g.contype = g.conaffinity = 0

    def bind(self, world: Any) -> None:
        """Remember the compiled scene's nominal light, cameras, sizes and surface colours."""
        if not self.active:
            return
        m = world.model
        self._nominal = {
            "cam_pos": m.cam_pos.copy(), "cam_quat": m.cam_quat.copy(),
            "light_pos": m.light_pos.copy(), "light_dir": m.light_dir.copy(),
            "light_diffuse": m.light_diffuse.copy(),
            "ambient": m.vis.headlight.ambient.copy(), "head_diffuse": m.vis.headlight.diffuse.copy(),
            "surface_rgba": {n: m.geom(n).rgba.copy() for n in SURFACES if _has_geom(m, n)},
            "surface_box": {n: (m.geom(f"var_{n}_tile0").pos.copy(), m.geom(f"var_{n}_tile0").size.copy())
                            for n in SURFACES if _has_geom(m, n)},
            "sizes": {n: (m.geom(n).size.copy(), float(m.geom(n).rbound[0])) for n in self.scaled},
        }
        self._tiles = {n: [m.geom(f"var_{n}_tile{i}").id for i in range(self.tile_counts[n])]
                       for n in SURFACES if _has_geom(m, n)}
        for ids in self._tiles.values():
            # compiled at their body's origin, the boxes are flagged "same frame as the body",
            # and kinematics would then ignore the places apply() gives them
            m.geom_sameframe[ids] = 0
        # the surfaces lie under everything a segmentation is searched for (objects, tapes)
        world.segmentation_skip = np.array([g for ids in self._tiles.values() for g in ids], int)
        self._bound = True

    # --------------------------------------------------------------- per episode
    def rng(self, seed: int, stream: int) -> np.random.Generator:
        return np.random.default_rng([int(seed), _SALT[self.level], stream])

    def apply(self, world: Any, seed: int) -> dict[str, Any]:
        """Draw this episode's light, camera poses, surfaces and object sizes; the record
        says what varied. Call before the task places its objects (a camera-defined pose,
        like the grasp tasks' pre-grasp pose, is then solved in the cameras the policy sees).
        One seed stream feeds every dimension, in this order, so a seed is one scene."""
        if not self.active:
            return {"level": "clean"}
        if not self._bound:
            raise RuntimeError("SceneVariation.apply before bind(world)")
        m = world.model
        rng = self.rng(seed, 1)
        record: dict[str, Any] = {"level": self.level}
        record["lights"], record["ambient_gain"] = self._vary_lights(m, rng)
        record["cameras"] = self._vary_cameras(m, rng)
        record["surfaces"] = self._vary_surfaces(m, rng)
        sizes = self._vary_sizes(m, rng)
        if sizes:
            record["object_scale"] = sizes
        mujoco.mj_forward(m, world.data)
        return record

    def _vary_lights(self, m: mujoco.MjModel, rng: np.random.Generator) -> tuple[list, float]:
        """Turn each light about the point it lights on the table, tint it, scale it; and
        scale the headlight's ambient."""
        s, n = self.spec, self._nominal
        lights = []
        for i in range(m.nlight):
            d0, p0 = n["light_dir"][i], n["light_pos"][i]
            aim = p0 + d0 * (-p0[2] / d0[2]) if d0[2] < -1e-6 else p0 + d0
            d = _tilt(d0, np.deg2rad(s.light_tilt_deg), rng)
            m.light_dir[i] = d
            m.light_pos[i] = aim - d * numerics.norm(aim - p0)
            gain = rng.uniform(*s.light_gain)
            tint = _warmth(rng, s.light_tint, brightness=0.0)
            m.light_diffuse[i] = np.clip(n["light_diffuse"][i] * gain * tint, 0.0, 1.0)
            lights.append({"dir": np.round(d, 3).tolist(), "gain": round(float(gain), 3),
                           "tint": np.round(tint, 3).tolist(),
                           "tilt_deg": round(math.degrees(math.acos(min(1.0, max(-1.0, numerics.dot(d, d0))))), 2)})
        amb = rng.uniform(*s.ambient_gain)
        m.vis.headlight.ambient[:] = n["ambient"] * amb
        return lights, round(float(amb), 3)

    def _vary_cameras(self, m: mujoco.MjModel, rng: np.random.Generator) -> dict[str, dict]:
        """A small move and turn of each camera, so image directions keep their signs."""
        s, n = self.spec, self._nominal
        cams = {}
        centre = np.array([0.45, 0.0, 0.0])
        for i in range(m.ncam):
            p0, q0 = n["cam_pos"][i], n["cam_quat"][i]
            shift = rng.uniform(-1.0, 1.0, 3) * s.camera_shift * numerics.norm(p0 - centre)
            angles = rng.uniform(-1.0, 1.0, 3) * np.deg2rad(s.camera_tilt_deg)
            dq = np.zeros(4)
            mujoco.mju_axisAngle2Quat(dq, angles / max(numerics.norm(angles), 1e-12),
                                      numerics.norm(angles))
            q = np.zeros(4)
            mujoco.mju_mulQuat(q, q0, dq)  # about the camera's own axes
            m.cam_pos[i] = p0 + shift
            m.cam_quat[i] = q
            cams[m.camera(i).name] = {"shift_m": np.round(shift, 4).tolist(),
                                      "turn_deg": np.round(np.degrees(angles), 2).tolist()}
        return cams

    def _vary_surfaces(self, m: mujoco.MjModel, rng: np.random.Generator) -> dict[str, dict]:
        """A pattern of painted boxes and a tint for the table and the floor, laid out once
        for the episode; the boxes a pattern leaves unused are collapsed and not drawn."""
        s, n = self.spec, self._nominal
        surfaces = {}
        for name, tiles in self._tiles.items():
            tint = _warmth(rng, s.surface_tint)
            rgba = n["surface_rgba"][name].copy()
            rgba[:3] = np.clip(rgba[:3] * tint, 0.0, 1.0)
            kinds = ("planks", "tiles", "mottled") if name == "table_top" else ("tiles", "mottled")
            kind = str(rng.choice(kinds))
            pos0, size0 = n["surface_box"][name]
            layout = _pattern(kind, rng, len(tiles), size0[:2])
            for gid, tile in zip(tiles, layout):
                if tile is None:
                    m.geom_size[gid] = 1e-6
                    m.geom_pos[gid] = pos0
                    m.geom_group[gid] = HIDDEN_GROUP
                    continue
                (cx, cy, hx, hy), tone = tile
                m.geom_group[gid] = SURFACE_GROUP
                m.geom_size[gid] = [hx, hy, size0[2]]
                m.geom_pos[gid] = [pos0[0] + cx, pos0[1] + cy, pos0[2]]
                shade = 1.0 - s.texture_contrast * tone
                m.geom_rgba[gid] = [*np.clip(rgba[:3] * shade, 0.0, 1.0), 1.0]
            surfaces[name] = {"pattern": kind, "tint": np.round(tint, 3).tolist()}
        return surfaces

    def _vary_sizes(self, m: mujoco.MjModel, rng: np.random.Generator) -> dict[str, float]:
        """Size factors of the objects whose size no prompt states."""
        sizes = {}
        for name, (size0, rb0) in self._nominal["sizes"].items():
            k = 1.0 + rng.uniform(-self.spec.object_scale, self.spec.object_scale)
            m.geom(name).size[:] = size0 * k
            m.geom(name).rbound[:] = rb0 * k
            sizes[name] = round(float(k), 3)
        return sizes

    def cull_unseen_surfaces(self, world: Any) -> int:
        """Leave out of this episode's renders the painted boxes that no camera sees (a floor
        box behind the table, a plank outside the frame); returns how many.

        Why: a box is a draw call on every frame, and a floor box behind the table is still
        rasterised and depth-tested, which on the CPU renderer cost about 5% of a lego frame.
        Only the surfaces are rendered for the test, so whatever moves in front of them can
        only hide more, never reveal a box: the frames stay pixel for pixel what they were.
        Call after :meth:`apply` (the cameras are placed); a camera that rides on a moving
        body could look anywhere, so then nothing is culled."""
        if not self.active or not self._tiles:
            return 0
        m = world.model
        if m.ncam == 0 or (m.cam_bodyid != 0).any() or (m.cam_mode != 0).any():
            return 0
        tiles = [g for ids in self._tiles.values() for g in ids if m.geom_group[g] != HIDDEN_GROUP]
        saved, skip = m.geom_group.copy(), world.segmentation_skip
        seen: set[int] = set()
        try:
            m.geom_group[:] = HIDDEN_GROUP
            m.geom_group[tiles] = SURFACE_GROUP
            world.segmentation_skip = np.zeros(0, int)
            for cam in range(m.ncam):
                ids = world.render_geom_ids(m.camera(cam).name)
                seen.update(int(g) for g in np.unique(ids[ids >= 0]))
        finally:
            m.geom_group[:] = saved
            world.segmentation_skip = skip
        unseen = [g for g in tiles if g not in seen]
        m.geom_group[unseen] = HIDDEN_GROUP
        return len(unseen)

    def reshoot(self, world: Any, seed: int, share: float = 0.35) -> dict[str, Any]:
        """The same scene photographed again a moment later: the lights and every camera
        nudged by ``share`` of this level's ranges from where :meth:`apply` put them (the
        surfaces stay). The task-level suites take their observation this way after the
        reference photo, as a real robot's two photos are never pixel-identical."""
        if not self.active:
            return {}
        s, m = self.spec, world.model
        rng = self.rng(seed, 5)
        out: dict[str, Any] = {"share": share, "lights": [], "cameras": {}}
        for i in range(m.nlight):
            d0 = m.light_dir[i].copy()
            d = _tilt(d0, np.deg2rad(s.light_tilt_deg * share), rng)
            m.light_dir[i] = d
            gain = 1.0 + rng.uniform(-1.0, 1.0) * share * (s.light_gain[1] - s.light_gain[0]) / 2
            m.light_diffuse[i] = np.clip(m.light_diffuse[i] * gain, 0.0, 1.0)
            out["lights"].append({"dir": np.round(d, 3).tolist(), "gain": round(float(gain), 3)})
        centre = np.array([0.45, 0.0, 0.0])
        for i in range(m.ncam):
            shift = (rng.uniform(-1.0, 1.0, 3) * s.camera_shift * share
                     * numerics.norm(m.cam_pos[i] - centre))
            angles = rng.uniform(-1.0, 1.0, 3) * np.deg2rad(s.camera_tilt_deg * share)
            dq, q = np.zeros(4), np.zeros(4)
            mujoco.mju_axisAngle2Quat(dq, angles / max(numerics.norm(angles), 1e-12),
                                      numerics.norm(angles))
            mujoco.mju_mulQuat(q, m.cam_quat[i].copy(), dq)
            m.cam_pos[i] = m.cam_pos[i] + shift
            m.cam_quat[i] = q
            out["cameras"][m.camera(i).name] = {"shift_m": np.round(shift, 4).tolist(),
                                                "turn_deg": np.round(np.degrees(angles), 2).tolist()}
        mujoco.mj_forward(m, world.data)
        return out

    def scale_of(self, geom: str, world: Any) -> float:
        """The size factor :meth:`apply` gave a scaled geom this episode (1 when clean)."""
        if not self.active or geom not in self._nominal["sizes"]:
            return 1.0
        return float(world.model.geom(geom).size[0] / self._nominal["sizes"][geom][0][0])

    def place_distractors(self, world: Any, seed: int,
                          keepout: Sequence[tuple[Sequence[float], float]] = (),
                          names: Sequence[str] | None = None,
                          rgba: dict[str, Sequence[float]] | None = None) -> list[dict]:
        """Put some of this level's distractors in their regions, clear of ``keepout``
        circles ((x, y), radius) and of each other; the rest wait out of view.

        ``names`` limits the draw to those distractors (a scene that two cameras share places
        each view's own); ``rgba`` paints some of them for this episode (the Lego suites'
        object of the target brick's colour, which changes from trial to trial)."""
        if not self.active or not self.distractors:
            return []
        rng = self.rng(seed, 2)
        m, d = world.model, world.data
        pool = [i for i, x in enumerate(self.distractors) if names is None or x.name in names]
        chosen = self._choose(rng, pool)
        lo, hi = self.spec.distractor_scale
        placed, out = [], []
        for i, dis in enumerate(self.distractors):
            mocap = m.body(f"distractor_{dis.name}").mocapid[0]
            geom = m.geom(f"distractor_{dis.name}")
            d.mocap_pos[mocap] = [0.0, 0.0, PARK_Z]  # parked out of view and not drawn
            geom.group[0] = HIDDEN_GROUP
            if i not in chosen:
                continue
            k = rng.uniform(lo, hi)
            geom.size[:] = np.array(_pad(dis.size)) * k
            radius = float(numerics.norm(np.array(dis.size[:2] if dis.shape == "box" else dis.size[:1])) * k)
            spot = _free_spot(rng, dis, radius, keepout, placed)
            if spot is None:
                continue
            xy, z = spot
            if rgba and dis.name in rgba:
                geom.rgba[:] = rgba[dis.name]
            geom.group[0] = DISTRACTOR_GROUP
            yaw = rng.uniform(-np.pi, np.pi)
            half = dis.half_height * k if not dis.flat else 0.0
            d.mocap_pos[mocap] = [xy[0], xy[1], z + half + (0.0015 if dis.flat else 0.0)]
            d.mocap_quat[mocap] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
            placed.append((xy, radius, z))
            out.append({"name": dis.name, "shares": dis.shares, "xyz": [round(float(xy[0]), 4),
                        round(float(xy[1]), 4), round(z, 4)], "scale": round(float(k), 3)})
        mujoco.mj_forward(m, d)
        return out

    def _choose(self, rng: np.random.Generator, pool: list[int]) -> set[int]:
        """Which of the ``pool`` distractors (indices) this episode places: the level's count
        of them, and, where the level asks for colour-sharers, always that many of those
        beside the count of the others (a colour-only reader meets an object of a key
        element's colour in every episode)."""
        count = int(rng.integers(self.spec.distractors[0], self.spec.distractors[1] + 1))
        if not self.spec.colour_sharers:
            return {pool[j] for j in rng.permutation(len(pool))[:count].tolist()}
        colour = [i for i in pool if self.distractors[i].shares_colour]
        others = [i for i in pool if not self.distractors[i].shares_colour]
        return ({others[j] for j in rng.permutation(len(others))[:count]}
                | {colour[j] for j in rng.permutation(len(colour))[:self.spec.colour_sharers]})

    # ----------------------------------------------------------------- frames
    def sensor(self, images: dict[str, np.ndarray], seed: int, step: int) -> dict[str, np.ndarray]:
        """Blur, noise and JPEG each raw camera frame (seeded by episode, step and camera).

        A full frame of Gaussian noise costs more than the rest of the sensor together, so a
        few noise fields a little larger than the frame are drawn once per episode and camera,
        and each frame adds one of them at a seeded offset: every frame gets other noise, at a
        fixed cost of a view and an add. The fields are kept as their positive and negative
        parts (two ``uint8`` fields): a saturating add of one and subtract of the other gives
        the pixels a signed ``int16`` add gives, five times faster."""
        if not self.active:
            return images
        with _opencv_threads(1):
            return self._sensor(images, seed, step)

    def _sensor(self, images: dict[str, np.ndarray], seed: int, step: int
                ) -> dict[str, np.ndarray]:
        s = self.spec
        ep = self.rng(seed, 3)  # per episode: one blur and one JPEG quality per camera
        out = {}
        for k, (cam, image) in enumerate(sorted(images.items())):
            sigma = float(ep.uniform(*s.blur_sigma))
            quality = int(ep.integers(s.jpeg_quality[0], s.jpeg_quality[1] + 1))
            bank = self._noise_bank(seed, k, image.shape)
            pick = np.random.default_rng([int(seed), _SALT[self.level], 4, step, k])
            i, dy, dx = (int(pick.integers(len(bank[0]))), int(pick.integers(NOISE_PAD)),
                         int(pick.integers(NOISE_PAD)))
            h, w = image.shape[:2]
            noise = (bank[0][i, dy:dy + h, dx:dx + w], bank[1][i, dy:dy + h, dx:dx + w])
            out[cam] = degrade(image, sigma, quality, noise)
        return {cam: out[cam] for cam in images}

    def _noise_bank(self, seed: int, k: int, shape: tuple[int, ...]
                    ) -> tuple[np.ndarray, np.ndarray]:
        """This episode's noise fields for camera ``k``: (positive part, negative part) as
        ``uint8``, from ``int16`` Gaussian fields of the level's sigma (see :meth:`sensor`)."""
        key = (int(seed), k, tuple(shape))
        cache = self.__dict__.setdefault("_banks", {})
        if key not in cache:
            if len(cache) > 8:  # one episode's cameras are what is needed; drop older ones
                cache.clear()
            h, w = shape[0] + NOISE_PAD, shape[1] + NOISE_PAD
            ch = shape[2] if len(shape) == 3 else 1
            bank = np.empty((NOISE_FIELDS, h, w, ch), np.int16)
            cv2.setRNGSeed(int(np.random.SeedSequence([int(seed), _SALT[self.level], 6, k])
                               .generate_state(1)[0] % 2**31))
            for f in bank:
                cv2.randn(f, (0.0,) * ch, (float(self.spec.noise_sigma),) * ch)
            bank = bank if len(shape) == 3 else bank[..., 0]
            cache[key] = (np.clip(bank, 0, 255).astype(np.uint8),
                          np.clip(-bank, 0, 255).astype(np.uint8))
        return cache[key]

    def sensor_settings(self, cameras: Sequence[str], seed: int) -> dict[str, dict[str, float]]:
        """The blur and JPEG quality :meth:`sensor` uses this episode, per camera (for the log)."""
        if not self.active:
            return {}
        ep = self.rng(seed, 3)
        out = {}
        for cam in sorted(cameras):
            out[cam] = {"blur_sigma": round(float(ep.uniform(*self.spec.blur_sigma)), 3),
                        "jpeg_quality": int(ep.integers(self.spec.jpeg_quality[0],
                                                        self.spec.jpeg_quality[1] + 1)),
                        "noise_sigma": self.spec.noise_sigma}
        return out


@contextmanager
def _opencv_threads(n: int) -> Iterator[None]:
    """OpenCV's thread pool at ``n`` threads for the block, then as it was.

    Why: on a frame this small OpenCV's pool costs more CPU than it saves (its workers spin
    while they wait): the sensor pass took 3.0 ms of CPU a frame with two threads and 2.6 ms
    with one, for the same pixels (docs/benchmarks.md, "Cost per step"). The pool size is
    process-wide, so another thread's OpenCV call in the meantime also runs on one thread:
    slower, never different."""
    before = cv2.getNumThreads()
    cv2.setNumThreads(n)
    try:
        yield
    finally:
        cv2.setNumThreads(before)


def degrade(image: np.ndarray, blur_sigma: float, quality: int,
            noise: np.ndarray | tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """One camera frame through a worse sensor: Gaussian blur (pixels), additive noise
    saturating to 0..255, JPEG at ``quality`` (100: none).

    ``noise`` is a signed field of the frame's shape, or (positive part, negative part) as
    two ``uint8`` fields, which give the same pixels for a fraction of the cost (a pixel's
    noise is in one part only, so add-then-subtract saturates as the signed add does)."""
    img = np.ascontiguousarray(image)
    if blur_sigma > 0.05:
        img = cv2.GaussianBlur(img, (0, 0), blur_sigma)
    if isinstance(noise, tuple):
        img = cv2.subtract(cv2.add(img, noise[0]), noise[1])
    elif noise is not None:
        img = cv2.add(img, noise, dtype=cv2.CV_8U)
    if quality < 100:
        bgr = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
        if not ok:  # pragma: no cover - OpenCV always encodes a uint8 frame
            raise RuntimeError("JPEG encoding failed")
        if _IMREAD_RGB is not None:  # the decoder writes RGB: one conversion fewer, same pixels
            img = cv2.imdecode(buf, _IMREAD_RGB)
        else:  # pragma: no cover - OpenCV before 4.10
            img = cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    return np.ascontiguousarray(img)


def _free_spot(rng: np.random.Generator, dis: Distractor, radius: float,
               keepout: Sequence[tuple[Sequence[float], float]], placed: list
               ) -> tuple[np.ndarray, float] | None:
    """A place ((x, y), surface height) in the distractor's region clear of the keep-out
    circles and of the distractors already ``placed``; None after 200 tries."""
    for _ in range(200):
        xy = np.array([rng.uniform(*dis.region[0]), rng.uniform(*dis.region[1])])
        z = float(rng.choice(dis.z))
        clear = all(numerics.norm(xy - np.asarray(c[:2], float)) > r + radius for c, r in keepout)
        clear &= all(numerics.norm(xy - p) > rp + radius + 0.01 or abs(z - pz) > 0.05
                     for p, rp, pz in placed)
        if clear:
            return xy, z
    return None


def _warmth(rng: np.random.Generator, amount: float, brightness: float | None = None) -> np.ndarray:
    """A per-channel colour factor that a real light or surface could have: warmer or cooler
    (red up and blue down, or the reverse) by up to ``amount``, and lighter or darker by up to
    ``brightness`` (default ``amount``). No green or magenta casts, which no room has."""
    w = rng.uniform(-amount, amount)
    b = 1.0 + rng.uniform(-1.0, 1.0) * (amount if brightness is None else brightness)
    return b * np.array([1.0 + w, 1.0, 1.0 - w])


def _has_geom(m: mujoco.MjModel, name: str) -> bool:
    return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name) >= 0


def _tilt(direction: np.ndarray, max_angle: float, rng: np.random.Generator) -> np.ndarray:
    """``direction`` turned by an angle up to ``max_angle`` about a random perpendicular axis."""
    d = np.asarray(direction, float) / numerics.norm(direction)
    axis = np.cross(d, rng.normal(size=3))
    axis /= numerics.norm(axis)
    a = rng.uniform(0.3, 1.0) * max_angle
    # Rodrigues' rotation of d about the unit axis by a
    out = d * np.cos(a) + np.cross(axis, d) * np.sin(a) + axis * numerics.dot(axis, d) * (1 - np.cos(a))
    return out / numerics.norm(out)


def _pattern(kind: str, rng: np.random.Generator, n: int, half: np.ndarray
             ) -> list[tuple[tuple[float, float, float, float], float] | None]:
    """Up to ``n`` boxes ((centre x, centre y, half x, half y) in the surface's frame, tone in
    0..1: 0 is the surface's colour, 1 the darkest) covering a surface of half sizes ``half``;
    ``None`` for the boxes a pattern does not use."""
    hx, hy = float(half[0]), float(half[1])
    out: list = []
    if kind == "planks":  # boards along x or y, a thin gap between them, a tone each
        along_x = bool(rng.random() < 0.5)
        k = int(rng.integers(6, min(n, 14) + 1))
        width = 2 * (hy if along_x else hx) / k
        for i in range(k):
            c = -(hy if along_x else hx) + (i + 0.5) * width
            box = (0.0, c, hx, width / 2) if along_x else (c, 0.0, width / 2, hy)
            out.append((box, float(rng.uniform(0.0, 1.0))))
    else:
        if kind == "tiles":  # large square tiles, alternating in tone like a checkerboard
            side = float(rng.uniform(0.25, 0.4)) * (1 if hx < 1 else 8)
            gap = 0.0
            jitter = -1.0
        else:  # mottled: a fine grid of tones, no gaps
            side = 2 * max(hx, hy) / int(np.sqrt(n))
            gap, jitter = 0.0, 1.0
        nx, ny = max(1, int(np.ceil(2 * hx / side))), max(1, int(np.ceil(2 * hy / side)))
        while nx * ny > n:
            side *= 1.1
            nx, ny = max(1, int(np.ceil(2 * hx / side))), max(1, int(np.ceil(2 * hy / side)))
        sx, sy = 2 * hx / nx, 2 * hy / ny
        for i in range(nx):
            for j in range(ny):
                box = (-hx + (i + 0.5) * sx, -hy + (j + 0.5) * sy, sx / 2 - gap / 2, sy / 2 - gap / 2)
                tone = (0.6 + 0.4 * rng.random()) * ((i + j) % 2) if jitter < 0 else rng.uniform(0, jitter)
                out.append((box, float(tone)))
    return out[:n] + [None] * (n - len(out[:n]))
