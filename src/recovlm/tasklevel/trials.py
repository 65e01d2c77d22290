"""Task-level trials: one failure on one structure set with one seed, rendered and cached.

A trial folder holds ``reference.png`` (the outcome the skill should have produced),
``observation.png`` (the world after the failure), both from the same camera, and
``trial.json``: the failure type, the symbolic ground truth (:class:`SymbolicState` of the
observation, :class:`ReferenceStructure` a recovery must reach), the task text a recoverer
is given, the seed's scene parameters, and what the physics measured after settling (brick
poses, tilts, snapped slots, held bricks), which the tests compare with the symbolic state.

Trials are cached under ``cache_dir()/<suite>/<set>/<failure>/seed<k>/`` keyed by the
generator version, so a rerun reads them back instantly.
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path
from typing import Any, Literal

import numpy as np
from PIL import Image
from pydantic import BaseModel, Field

from recovlm.skills.failures import (FAILURES, PICK_FAILURES, PLACE_FAILURES, STRUCTURE_SETS,
                                     SUITES, FailureScenario, FailureType,
                                     build_scenario)
from recovlm.skills.state import Brick, ReferenceStructure, SymbolicState

from . import scenes
from .scenes import BrickPose, Layout, LegoWorld

GENERATOR_VERSION = "1"
#: and of the varied trials' scenes, which sit inside the generator's folder: 2 added the
#: objects of the target brick's colour (clean trials are unchanged)
VARIED_VERSION = "2"
#: a suite id of the failure table (``failure_types.yaml``): lego-pick | lego-place
Suite = Literal[tuple(SUITES)]  # type: ignore[valid-type]


def suite_failures(suite: str) -> list[FailureType]:
    """The failure types of a suite in the paper's order, then the success case."""
    phase = SUITES[suite]
    return [*(PICK_FAILURES if phase == "pick" else PLACE_FAILURES), FailureType.NONE]


def cache_dir() -> Path:
    root = os.environ.get("RECOVLM_TRIALS_DIR")
    if root:
        return Path(root)
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
    return base / "recovlm" / "tasklevel" / f"v{GENERATOR_VERSION}"


class Trial(BaseModel):
    suite: str
    phase: str
    structure_set: str
    failure: FailureType
    seed: int
    task: str  # what the robot was asked to do, in words a recoverer is given
    target_color: str
    state: SymbolicState  # the observation's ground truth
    reference: ReferenceStructure
    reference_state: SymbolicState  # the reference image's world
    camera: str
    #: the scene variation level the trial was rendered at (:mod:`recovlm.sim.variation`)
    variation: str = "clean"
    scene: dict[str, Any] = Field(default_factory=dict)
    physical: dict[str, Any] = Field(default_factory=dict)  # observation, measured
    physical_reference: dict[str, Any] = Field(default_factory=dict)
    reference_image: str = "reference.png"
    observation_image: str = "observation.png"
    folder: str = ""
    generation_s: float = 0.0

    @property
    def id(self) -> str:
        return trial_id(self.suite, self.structure_set, self.failure, self.seed)

    def scenario(self) -> FailureScenario:
        return FailureScenario(failure=self.failure, phase=self.phase,  # type: ignore[arg-type]
                               structure_set=self.structure_set, initial=self.state,
                               reference=self.reference, description=self.task)

    def image_paths(self) -> tuple[Path, Path]:
        f = Path(self.folder)
        return f / self.reference_image, f / self.observation_image


def task_text(phase: str, structure_set: str, target_color: str) -> str:
    ss = STRUCTURE_SETS[structure_set]
    if phase == "pick":
        return (f"The robot is building a Lego model ({ss.description}). Its current step is to "
                f"pick up exactly one {target_color} brick from the pickup area.")
    return (f"The robot is building a Lego model ({ss.description}). Its current step is to "
            f"place the {target_color} brick it holds at its position in the structure "
            f"on the baseplate.")


# ----------------------------------------------------------------------------- layouts
def _pickup_items(rng: np.random.Generator, colors: list[str]) -> list[tuple[str, tuple, tuple]]:
    """Positions and yaws for the spare bricks: random cells of a 4x3 grid on the mat, jittered
    (so they never overlap), each with a random yaw."""
    nx, ny = 4, 3
    cells = rng.permutation(nx * ny)[: len(colors)]
    items: list[tuple[str, tuple, tuple]] = []
    px = 2 * (scenes.PICKUP_HALF[0] - 0.028) / (nx - 1)
    py = 2 * (scenes.PICKUP_HALF[1] - 0.028) / (ny - 1)
    for c, cell in zip(colors, cells):
        i, j = divmod(int(cell), ny)
        p = (np.array(scenes.PICKUP_CENTER) - [scenes.PICKUP_HALF[0] - 0.028,
                                               scenes.PICKUP_HALF[1] - 0.028]
             + [i * px, j * py] + rng.uniform(-0.005, 0.005, 2))
        yaw = rng.uniform(-0.35, 0.35)
        quat = (float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2)))
        items.append((c, (float(p[0]), float(p[1]), scenes.BRICK_H / 2 + 1e-4), quat))
    return items


def _layout(state: SymbolicState, phase: str, items: list, tilt: dict | None) -> Layout:
    bricks: list[BrickPose] = []
    pool = list(items)
    for b in state.pickup_area:  # take spare bricks of the right colour, in mat order
        for k, it in enumerate(pool):
            if it[0] == b.color:
                bricks.append(BrickPose(b.color, it[1], it[2]))
                pool.pop(k)
                break
    drop: list[int] = []
    for b in state.structure:
        assert b.slot is not None
        c = scenes.slot_center(b.slot)
        if b.tilted and tilt is not None:
            a = np.radians(tilt["angle_deg"])
            axis = np.array(tilt["axis"], float)
            quat = (float(np.cos(a / 2)), *(float(v) for v in np.sin(a / 2) * axis))
            # knocked onto its side: the centre sits a half width above the support top
            bottom = c[2] - scenes.BRICK_H / 2
            pos = np.array([c[0] + tilt["dx"], c[1] + tilt["dy"],
                            bottom + scenes.BRICK_HALF + 0.002])
            drop.append(len(bricks))
            bricks.append(BrickPose(b.color, tuple(pos), quat))
        else:
            bricks.append(BrickPose(b.color, tuple(c)))
    if phase == "pick":
        grip = (scenes.PICKUP_CENTER[0] - 0.03, scenes.PICKUP_CENTER[1], scenes.PICK_HOVER_Z)
    else:
        c = scenes.slot_center(state.place_slot)
        grip = (float(c[0]), float(c[1]),
                float(c[2] + scenes.BRICK_H / 2 + scenes.PLACE_CLEARANCE))
    return Layout(phase=phase, gripper_pos=grip, held=state.held_colors(), bricks=bricks,
                  drop=drop or None)


def _distractors(rng: np.random.Generator, ss_id: str) -> list[str]:
    n = int(rng.integers(1, 3))
    return [str(c) for c in rng.choice(scenes.DISTRACTOR_COLORS, size=n, replace=False)]


def _reference_state(sc: FailureScenario) -> SymbolicState:
    """The world of the reference image: the skill's intended outcome."""
    ok = build_scenario(FailureType.NONE, sc.structure_set, phase=sc.phase)
    return ok.initial


#: the process's compiled Lego scenes, one per variation level: threads of a worker process
#: share them, taking turns at the GL lock and releasing the scene's OpenGL context before
#: they let go (:meth:`recovlm.eval.kinds.Worker.gl_turn`)
_WORLDS: dict[str, LegoWorld] = {}
_WORLDS_LOCK = threading.Lock()


def _world(variation: str = "clean") -> LegoWorld:
    """The compiled Lego scene for a variation level (a varied scene has textured surfaces),
    built on first use."""
    with _WORLDS_LOCK:
        if variation not in _WORLDS:
            from recovlm.sim.variation import SceneVariation
            distractors = [d for ds in scenes.SUITE_DISTRACTORS.values() for d in ds]
            _WORLDS[variation] = LegoWorld(None if variation == "clean"
                                           else SceneVariation(variation, distractors))
        return _WORLDS[variation]


def trial_folder(root: Path | None, suite: str, structure_set: str, failure: FailureType,
                 seed: int, variation: str = "clean") -> Path:
    """Where a trial is cached: clean trials where they always were, varied ones under
    ``variation-<level>-v<VARIED_VERSION>/`` beside them."""
    base = Path(root or cache_dir())
    if variation != "clean":
        base = base / f"variation-{variation}-v{VARIED_VERSION}"
    return base / suite / structure_set / failure.value / f"seed{seed}"


def generate_trial(suite: str, structure_set: str, failure: FailureType | str, seed: int,
                   root: Path | None = None, force: bool = False,
                   variation: str = "clean") -> Trial:
    """The trial for (suite, set, failure, seed) at a variation level, from the cache or
    freshly rendered.

    Safe for processes sharing one cache (parallel tests, two suites at once): a trial is
    rendered under an exclusive lock on its folder, and the others wait and read it."""
    from recovlm.sim.variation import check_level

    failure = FailureType(failure)
    variation = check_level(variation)
    folder = trial_folder(root, suite, structure_set, failure, seed, variation)
    meta = folder / "trial.json"
    if meta.exists() and not force:
        return _read_trial(meta)
    import fcntl

    folder.mkdir(parents=True, exist_ok=True)
    with open(folder.parent / f"{folder.name}.lock", "a") as lock:
        fcntl.flock(lock.fileno(), fcntl.LOCK_EX)  # released when the file closes
        if meta.exists() and not force:  # rendered by another process while we waited
            return _read_trial(meta)
        return _render_trial(suite, structure_set, failure, seed, folder, variation)


def _read_trial(meta: Path) -> Trial:
    t = Trial.model_validate_json(meta.read_text(encoding="utf-8"))
    t.folder = str(meta.parent)
    return t


class TrialScene(BaseModel):
    """Everything needed to lay a trial out in physics, derived from its key alone."""

    scenario: FailureScenario
    state: SymbolicState  # the observation's ground truth (pickup area with distractors)
    reference_state: SymbolicState
    items: list[Any]  # spare bricks on the mat: (colour, position, quaternion)
    tilt: dict[str, Any] | None  # how the collapsed brick is dropped
    distractors: list[str]

    def observation_layout(self) -> Layout:
        return _layout(self.state, self.scenario.phase, self.items, self.tilt)

    def reference_layout(self) -> Layout:
        return _layout(self.reference_state, self.scenario.phase, self.items, None)


def trial_scene(suite: str, structure_set: str, failure: FailureType | str, seed: int
                ) -> TrialScene:
    """The seeded scene of a trial: the same layout every time for the same key, so a plan
    can be executed from the very failure state the observation image shows."""
    failure = FailureType(failure)
    phase = SUITES[suite]
    sc = build_scenario(failure, structure_set, phase=phase)
    # Seed stream from the trial key, so a trial does not depend on which others were made.
    key = [ord(ch) for ch in f"{suite}|{structure_set}|{failure.value}"]
    rng = np.random.default_rng([seed, *key])
    layout_rng = np.random.default_rng([seed, *(ord(ch) for ch in structure_set), 7])
    distract = _distractors(layout_rng, structure_set)
    ss = STRUCTURE_SETS[structure_set]
    stock = [c for c, n in ss.pickup_colors.items() for _ in range(n)] + distract
    order = layout_rng.permutation(len(stock))
    items = _pickup_items(layout_rng, [stock[i] for i in order])
    extra = [Brick(color=c) for c in distract]
    state = sc.initial.model_copy(update={"pickup_area": [*sc.initial.pickup_area, *extra]},
                                  deep=True)
    ref_state = _reference_state(sc)
    ref_state = ref_state.model_copy(update={"pickup_area": [*ref_state.pickup_area, *extra]},
                                     deep=True)
    tilt = None
    if failure is FailureType.COLLAPSE:
        sign = 1.0 if rng.random() < 0.5 else -1.0
        axis = [0.0, sign, 0.0] if rng.random() < 0.5 else [sign, 0.0, 0.0]
        tilt = {"angle_deg": float(rng.uniform(80, 90)), "axis": axis,
                "dx": float(rng.uniform(-0.004, 0.004)), "dy": float(rng.uniform(-0.004, 0.004))}
    return TrialScene(scenario=sc, state=state, reference_state=ref_state, items=items,
                      tilt=tilt, distractors=distract)


def jitter_rng(structure_set: str, seed: int) -> np.random.Generator:
    """The stream of a trial's camera and light jitter."""
    return np.random.default_rng([seed, 99, *(ord(ch) for ch in structure_set)])


def _render_trial(suite: str, structure_set: str, failure: FailureType, seed: int,
                  folder: Path, variation: str = "clean") -> Trial:
    phase = SUITES[suite]
    meta = folder / "trial.json"
    t0 = time.perf_counter()
    ts = trial_scene(suite, structure_set, failure, seed)
    sc, state, ref_state, tilt, distract = (ts.scenario, ts.state, ts.reference_state, ts.tilt,
                                            ts.distractors)

    lw = _world(variation)
    sv = lw.variation
    # the level's scene (light, cameras, surfaces) replaces the clean suite's small jitter;
    # its seed is the trial key's, so the reference and the failure share their scene
    key = [ord(ch) for ch in f"{suite}|{structure_set}|{failure.value}"]
    var_seed = int(np.random.SeedSequence([seed, *key]).generate_state(1)[0])
    scene_params = lw.apply_jitter(jitter_rng(structure_set, seed)) if sv is None else {
        "variation": sv.apply(lw.world, var_seed)}
    scene_params |= {"distractors": distract, "collapse_drop": tilt}
    cam = scenes.CAMERAS[phase].name
    folder.mkdir(parents=True, exist_ok=True)
    color, layouts = sc.initial.target_color, (ts.reference_layout(), ts.observation_layout())
    lw.setup(layouts[0])
    placed = lw.place_distractors(layouts, var_seed, color)
    ref_img = lw.render(phase)
    phys_ref = lw.measure()
    if sv is not None:  # the observation is another photo, a moment later, by the same camera
        scene_params["variation"]["observation_reshoot"] = sv.reshoot(lw.world, var_seed)
        scene_params["variation"]["sensor"] = sv.sensor_settings([cam], var_seed)
        scene_params["variation"]["distractors"] = placed
        ref_img = sv.sensor({cam: ref_img}, var_seed, 0)[cam]
    lw.setup(layouts[1])
    lw.place_distractors(layouts, var_seed, color)
    obs_img = lw.render(phase)
    if sv is not None:
        obs_img = sv.sensor({cam: obs_img}, var_seed, 1)[cam]
    phys = lw.measure()
    Image.fromarray(ref_img).save(folder / "reference.png")
    Image.fromarray(obs_img).save(folder / "observation.png")
    trial = Trial(suite=suite, phase=phase, structure_set=structure_set, failure=failure,
                  seed=seed, task=task_text(phase, structure_set, sc.initial.target_color),
                  target_color=sc.initial.target_color, state=state, reference=sc.reference,
                  reference_state=ref_state, camera=cam, variation=variation,
                  scene=scene_params, physical=phys,
                  physical_reference=phys_ref, folder=str(folder),
                  generation_s=round(time.perf_counter() - t0, 3))
    tmp = meta.with_suffix(".json.tmp")
    tmp.write_text(trial.model_dump_json(indent=2), encoding="utf-8")
    tmp.replace(meta)
    return trial


def trial_id(suite: str, structure_set: str, failure: FailureType, seed: int) -> str:
    """A trial's id, as its records and its folder name it."""
    return f"{suite}/{structure_set}/{failure.value}/seed{seed}"


def trial_keys(suite: str, seeds: int = 5, structure_sets: list[str] | None = None,
               failures: list[FailureType] | None = None, *, seed: int = 0
               ) -> list[tuple[str, FailureType, int]]:
    """(structure set, failure type, trial seed) of a suite run: seeds ``seed .. seed+seeds-1``
    for every set and type (the paper: seeds 0-4 x 3 sets = 15 trials per type)."""
    if seeds < 1:
        raise ValueError(f"a suite needs at least one seed, got {seeds}")
    if seed < 0:
        raise ValueError(f"trial seeds are non-negative, got {seed}")
    unknown = [s for s in structure_sets or [] if s not in STRUCTURE_SETS]
    if unknown:
        raise ValueError(f"unknown structure set(s) {unknown}; choose from {list(STRUCTURE_SETS)}")
    sets = structure_sets or list(STRUCTURE_SETS)
    fails = [FailureType(f) for f in failures] if failures else suite_failures(suite)
    return [(s, f, k) for f in fails for s in sets for k in range(seed, seed + seeds)]


def generate_suite(suite: str, seeds: int = 5, root: Path | None = None, force: bool = False,
                   structure_sets: list[str] | None = None,
                   failures: list[FailureType] | None = None, *, seed: int = 0,
                   variation: str = "clean") -> list[Trial]:
    return [generate_trial(suite, s, f, k, root=root, force=force, variation=variation)
            for s, f, k in trial_keys(suite, seeds, structure_sets, failures, seed=seed)]


def failure_name(f: FailureType | str) -> str:
    return FAILURES[FailureType(f)].name
