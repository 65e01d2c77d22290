"""Monitored Lego builds (task ``lego-build``): a build program run by the arm, one failure
injected physically, and a recoverer that watches every pick and place and recovers.

A build is N bricks (default 3) of distinct colours on a seeded structure: columns on every
other slot of the baseplate's middle row (:data:`COLUMNS`), each brick either on top of the
previous one (two levels at most) or in a free column. The robot runs the program with the executed skills of :mod:`.execution`
(Move to pickup, Pick <colour>, Move to place, Place, per brick). At one seeded skill a failure
of one of the paper's eight types is injected *physically*, as a scene event the motion then
lives with (seed k gets type k mod 8, so 20 seeds hold every type at least twice):

========================== ==================================================================
fail_to_pick               the fingers close on the brick but it slips: the hand lifts empty
pick_multiple              a second brick of the colour sticks under the grasped one (the
                           stud weld the pick trials use)
pick_wrong_color           the pick takes a brick of a distractor colour
pick_multiple_wrong_color  a distractor brick sticks under the grasped one
fail_to_place              the fingers do not open: the hand rises with the brick
place_wrong_color          a distractor brick has taken the held brick's place in the hand
                           (the two are exchanged before the place)
place_wrong_position       the place lands on the slot in front of the build position
collapse                   the brick is let go tilted over its slot and falls on its side
========================== ==================================================================

The monitor works as in the paper: after every Pick and Place it compares the expected image
(the same skill run without the fault from the same state: the world is snapshotted, run
clean, rendered, and restored) with the observed one. On a failure it plans, the plan is
executed, and it looks again, up to ``rounds`` times. Moves are not checked (they cannot fail
here: a move lands within a fraction of a millimetre). The monitor is either recoverer
(:mod:`.monitor`): the reference (``--policy reference``) or a VLM (``--policy vlm --vlm
SPEC``), whose every request is counted with its cost.

Scene variation (:class:`Photos`): at ``clean`` the two images of a clean step are identical,
so false alarms are 0 by construction; at ``mild`` and ``hard`` every observed image is
another photo of the same scene (light and camera nudged, fresh sensor noise), never
pixel-identical to the expected one, so the false-alarm rate (Wilson interval over the clean
checks) measures something.

A build is *completed* when the final structure matches the program (R's test: each brick
within half a stud, right colour, upright, nothing else on the plate, the hand empty).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from PIL import Image
from pydantic import BaseModel, Field

from recovlm.skills.failures import FAILURE_IDS, FailureType
from recovlm.skills.library import Skill, SkillCall, SkillEffect
from recovlm.skills.state import PlacedBrick, ReferenceStructure, Slot

from . import scenes
from .execution import (SkillExecutor, SkillReport, damped_fingers, location_pose,
                        physical_differences)
from .monitor import Look, Monitor
from .scenes import BrickPose, Layout, LegoWorld

BUILD_COLORS = ("red", "green", "blue", "yellow")
DISTRACTORS = ("orange", "purple")
DEFAULT_BRICKS = 3
#: the columns a build uses: every other slot of the plate's middle row. Side by side at one
#: slot's pitch, bricks stand 0.4 mm apart and, without studs to guide them, a placed brick
#: pushed its neighbour a centimetre in most tries; a free slot between columns avoids that
COLUMNS = (-1, 1, 3)
DEFAULT_ROUNDS = 2
BUILD_VERSION = "1"


class BuildProgram(BaseModel):
    """What one build seed asks for, and where its failure is injected."""

    seed: int
    bricks: list[PlacedBrick]
    mat: list[str]  # colours of the bricks on the pickup mat at the start
    failure: FailureType
    failure_brick: int  # index into bricks: its Pick (pick failures) or Place gets the fault
    wrong_slot: Slot  # where place_wrong_position lands

    @property
    def phase(self) -> str:
        return "pick" if FAILURE_IDS.index(self.failure.value) < 4 else "place"


def make_program(seed: int, n_bricks: int = DEFAULT_BRICKS) -> BuildProgram:
    """The seeded build: colours, slots, the mat's stock, the failure and where it strikes."""
    if not 1 <= n_bricks <= len(BUILD_COLORS):
        raise ValueError(f"a build has 1 to {len(BUILD_COLORS)} bricks, got {n_bricks}")
    if seed < 0:
        raise ValueError(f"build seeds are non-negative, got {seed}")
    rng = np.random.default_rng([seed, 4242])
    colors = [str(c) for c in rng.permutation(BUILD_COLORS)[:n_bricks]]
    columns = list(COLUMNS)
    slots = [Slot(x=int(columns[int(rng.integers(len(columns)))]), y=0, level=0)]
    for _ in range(1, n_bricks):
        last = slots[-1]
        used = {(s.x, s.level) for s in slots}
        options = []
        if last.level == 0 and (last.x, 1) not in used:
            options.append(Slot(x=last.x, y=0, level=1))
        options += [Slot(x=x, y=0, level=0) for x in columns if (x, 0) not in used]
        slots.append(options[int(rng.integers(len(options)))])
    failure = FailureType(FAILURE_IDS[seed % len(FAILURE_IDS)])
    k = int(rng.integers(n_bricks))
    stock = [c for c in colors for _ in range(2)] + [colors[k]] + list(DISTRACTORS)
    target = slots[k]
    return BuildProgram(seed=seed, bricks=[PlacedBrick(color=c, slot=s)
                                          for c, s in zip(colors, slots)],
                        mat=stock, failure=failure, failure_brick=k,
                        wrong_slot=Slot(x=target.x, y=-1, level=0))


class FaultyExecutor(SkillExecutor):
    """The executor with one fault armed: the next Pick or Place (whichever the fault belongs
    to) goes wrong the way :mod:`this module <.build>`'s table says, then it disarms."""

    def __init__(self, *args: Any, program: BuildProgram, **kw: Any) -> None:
        super().__init__(*args, **kw)
        self.program = program
        self.fault: FailureType | None = None

    def _color_index(self, color: str, exclude: set[int]) -> int | None:
        obs = self.observe()
        for i, b in zip(obs.pickup, obs.state.pickup_area):
            if b.color == color and b.upright and i not in exclude:
                return i
        return None

    def run(self, call: SkillCall, index: int = 0) -> SkillReport:
        if self.fault is FailureType.PICK_WRONG_COLOR and call.skill is Skill.PICK:
            self.fault = None
            call = SkillCall(skill=Skill.PICK, color=DISTRACTORS[0], text=call.text)
        return super().run(call, index)

    def _do_pick(self, idx: int) -> None:
        super()._do_pick(idx)
        f = self.fault
        if f in (FailureType.PICK_MULTIPLE, FailureType.PICK_MULTIPLE_WRONG_COLOR):
            self.fault = None
            color = (self.target_color if f is FailureType.PICK_MULTIPLE else DISTRACTORS[1])
            j = self._color_index(color, {idx})
            if j is not None:  # stuck under the grasped brick, stud to tube
                pos, mat = self._pose(idx)
                quat = np.zeros(4)
                mujoco.mju_mat2Quat(quat, mat.reshape(-1))
                self.w.set_free_body_pose(f"brick{j}", pos - [0, 0, scenes.BRICK_H], quat)
                self.lw._weld(self.lw.eq_stack, self.lw.brick_ids[idx], self.lw.brick_ids[j])
                self._rest(100)

    def _secure(self, idx: int) -> None:
        if self.fault is FailureType.FAIL_TO_PICK:  # it slips out of the fingers
            self.fault = None
            self._gripper(0.22)
            return
        super()._secure(idx)

    def _do_place(self, effect: SkillEffect, held: list[int]) -> None:
        f = self.fault
        if effect.put == "structure" and f is FailureType.PLACE_WRONG_POSITION:
            self.fault = None
            effect = effect.model_copy(update={"put_slot": self.program.wrong_slot})
        elif effect.put == "structure" and f is FailureType.PLACE_WRONG_COLOR:
            self.fault = None
            j = self._color_index(DISTRACTORS[0], set(held))
            if j is not None:  # the two bricks change places: j in the hand, held on the mat
                h = held[-1]
                ph, mh = self._pose(h)
                pj, mj = self._pose(j)
                qh, qj = np.zeros(4), np.zeros(4)
                mujoco.mju_mat2Quat(qh, mh.reshape(-1))
                mujoco.mju_mat2Quat(qj, mj.reshape(-1))
                self.w.set_free_body_pose(f"brick{j}", ph, qh)
                self.w.set_free_body_pose(f"brick{h}", pj, qj)
                self._secure(j)
                held = [j]
                self._rest(100)
        super()._do_place(effect, held)

    def _release(self, aim=None) -> None:
        f = self.fault
        if f is FailureType.FAIL_TO_PLACE:  # the fingers stay shut; the hand rises with it
            self.fault = None
            return
        if f is FailureType.COLLAPSE:
            self.fault = None
            held = self.held_indices()
            h = held[-1]
            p, _ = self._pose(h)
            super()._release(aim)
            a = np.radians(85.0)
            self.w.set_free_body_pose(f"brick{h}", p + [0, 0, scenes.BRICK_HALF - scenes.BRICK_H / 2
                                                        + 0.002],
                                      (float(np.cos(a / 2)), float(np.sin(a / 2)), 0.0, 0.0))
            self._rest(600)
            return
        super()._release(aim)


class BuildResult(BaseModel):
    """One monitored build: what happened at every checked skill, and the outcome."""

    seed: int
    program: BuildProgram
    variation: str = "clean"
    scene: dict[str, Any] = Field(default_factory=dict)  # what the camera's scene varied
    completed: bool = False
    differences: list[str] = Field(default_factory=list)
    detected: bool = False  # the injected failure was seen at its check
    recovered: bool = False  # after at most ``rounds`` plans the monitor saw no failure
    rounds: int = 0  # plans executed for the injected failure
    skills_executed: int = 0
    checks: int = 0
    clean_checks: int = 0
    false_alarms: int = 0
    model_calls: int = 0
    cost_usd: float = 0.0
    events: list[dict[str, Any]] = Field(default_factory=list)
    wall_s: float = 0.0


def _snapshot(ex: SkillExecutor) -> dict[str, Any]:
    m, d = ex.w.model, ex.w.data
    size = mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_INTEGRATION)
    state = np.zeros(size)
    mujoco.mj_getState(m, d, state, mujoco.mjtState.mjSTATE_INTEGRATION)
    return {"state": state, "eq_data": m.eq_data.copy(), "eq_obj1id": m.eq_obj1id.copy(),
            "eq_obj2id": m.eq_obj2id.copy(), "target_mat": ex.w.target_mat.copy(),
            "held_body": ex.w.held_body, "location": ex.location, "order": list(ex.order),
            "fault": getattr(ex, "fault", None)}


def _restore(ex: SkillExecutor, snap: dict[str, Any]) -> None:
    m, d = ex.w.model, ex.w.data
    m.eq_data[:] = snap["eq_data"]
    m.eq_obj1id[:] = snap["eq_obj1id"]
    m.eq_obj2id[:] = snap["eq_obj2id"]
    mujoco.mj_setState(m, d, snap["state"], mujoco.mjtState.mjSTATE_INTEGRATION)
    mujoco.mj_forward(m, d)
    ex.w.target_mat = snap["target_mat"].copy()
    ex.w.held_body = snap["held_body"]
    ex.location = snap["location"]
    ex.order = list(snap["order"])
    if hasattr(ex, "fault"):
        ex.fault = snap["fault"]


class Photos:
    """The build's camera: the expected and the observed photo of every check, saved as PNG
    (lossless) in ``folder``.

    At ``clean`` the scene gets the suites' small seeded jitter once, and both photos of a
    check come from the same camera: a clean step's two images are identical. At ``mild`` and
    ``hard`` the level's scene (:meth:`SceneVariation.apply`, seeded from the build seed) is
    laid once; the expected photo is taken in it, and every observed photo is another photo a
    moment later (:meth:`SceneVariation.reshoot`: light and camera nudged) with its own
    sensor noise, as the suites take theirs; the camera then goes back. So at those levels
    no observation is pixel-identical to its expected image, and false alarms mean something.
    """

    POSE = ("cam_pos", "cam_quat", "light_dir", "light_pos", "light_diffuse")

    def __init__(self, lw: LegoWorld, seed: int, folder: Path) -> None:
        self.lw, self.sv, self.folder = lw, lw.variation, Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.shots = 0
        if self.sv is None:
            self.scene = lw.apply_jitter(np.random.default_rng([seed, 99]))
            return
        self.var_seed = int(np.random.SeedSequence([seed, 4243]).generate_state(1)[0])
        self.scene = {"variation": self.sv.apply(lw.world, self.var_seed)}
        m = lw.world.model
        self._pose = {k: getattr(m, k).copy() for k in self.POSE}

    def shoot(self, phase: str, name: str, *, reshoot: bool) -> Path:
        """Render the ``phase`` camera (another photo a moment later with ``reshoot``)."""
        k = self.shots
        self.shots += 1
        if self.sv is not None and reshoot:
            self.sv.reshoot(self.lw.world, self.var_seed + k)
        img = self.lw.render(phase)
        if self.sv is not None:
            cam = scenes.CAMERAS[phase].name
            img = self.sv.sensor({cam: img}, self.var_seed, k)[cam]
            if reshoot:
                m = self.lw.world.model
                for key, value in self._pose.items():
                    getattr(m, key)[:] = value
                mujoco.mj_forward(m, self.lw.world.data)
        path = self.folder / f"{k:02d}_{name}.png"
        Image.fromarray(img).save(path)
        return path


def _look_record(look: Look) -> dict[str, Any]:
    return look.model_dump(exclude={"turns"})


class Build:
    """One monitored build in progress: the executor, the camera, the monitor, the result."""

    def __init__(self, program: BuildProgram, monitor: Monitor, rounds: int, lw: LegoWorld,
                 images: Path) -> None:
        from .trials import _pickup_items

        self.program, self.monitor, self.rounds, self.lw = program, monitor, rounds, lw
        rng = np.random.default_rng([program.seed, 77])
        self.photos = Photos(lw, program.seed, images)
        items = _pickup_items(rng, [program.mat[i] for i in rng.permutation(len(program.mat))])
        hover, _ = location_pose("pickup", program.bricks[0].slot)
        lw.setup(Layout(phase="pick", gripper_pos=tuple(hover), held=[],
                        bricks=[BrickPose(c, p, q) for c, p, q in items]))
        self.res = BuildResult(seed=program.seed, program=program,
                               variation=lw.variation.level if lw.variation else "clean",
                               scene=self.photos.scene)
        self.ex = FaultyExecutor(lw, location="pickup", target_color=program.bricks[0].color,
                                 place_slot=program.bricks[0].slot, program=program)

    def run(self) -> BuildResult:
        program, ex = self.program, self.ex
        for bi, brick in enumerate(program.bricks):
            ex.target_color, ex.place_slot = brick.color, brick.slot
            for call in (SkillCall(skill=Skill.MOVE_TO_PICKUP),
                         SkillCall(skill=Skill.PICK, color=brick.color),
                         SkillCall(skill=Skill.MOVE_TO_PLACE), SkillCall(skill=Skill.PLACE)):
                phase = {Skill.PICK: "pick", Skill.PLACE: "place"}.get(call.skill)
                if phase is None:  # moves are not checked: they land within a fraction of a mm
                    self.res.skills_executed += 1
                    ex.run(call)
                else:
                    self._check(bi, brick, call, phase)
        held = [dict(self.lw.active)[i] for i in ex.held_indices()]
        reference = ReferenceStructure(structure=program.bricks, held=[])
        self.res.differences = physical_differences(self.lw, reference, held)
        self.res.completed = not self.res.differences
        return self.res

    def _look(self, expected: Path, observed: Path, phase: str, color: str, task: str,
              turns: list[dict[str, Any]]) -> Look:
        look = self.monitor.look(expected, observed, phase, color, task)
        self.res.model_calls += look.calls
        self.res.cost_usd += look.cost_usd
        turns.extend(look.turns)
        return look

    def _check(self, bi: int, brick: PlacedBrick, call: SkillCall, phase: str) -> None:
        """Run a Pick or Place (with the fault where it is injected), look, recover."""
        from .monitor import build_task

        program, ex, res = self.program, self.ex, self.res
        faulty = bi == program.failure_brick and phase == program.phase
        before = _snapshot(ex)
        rep = ex.run(call)  # the skill as it should go: the expected image
        expected = self.photos.shoot(phase, f"brick{bi}_{phase}_expected", reshoot=False)
        if faulty:
            _restore(ex, before)
            ex.fault = program.failure
            rep = ex.run(call)
            ex.fault = None
        res.skills_executed += 1
        observed = self.photos.shoot(phase, f"brick{bi}_{phase}_observed", reshoot=True)
        task = build_task(program.bricks, phase, brick.color)
        turns: list[dict[str, Any]] = []
        look = self._look(expected, observed, phase, brick.color, task, turns)
        res.checks += 1
        res.clean_checks += not faulty
        res.false_alarms += (not faulty) and look.detected
        if faulty:
            res.detected = look.detected
        event: dict[str, Any] = {
            "brick": bi, "skill": str(call), "injected": program.failure.value if faulty else None,
            "skill_ok": rep.ok, "detected": look.failure_type if look.detected else "none",
            "look": _look_record(look), "expected": str(expected), "observed": str(observed),
            "plans": [], "turns": turns}
        r = 0
        while look.detected and r < self.rounds:
            r += 1
            plan = look.plan
            steps = self._execute(plan)
            observed = self.photos.shoot(phase, f"brick{bi}_{phase}_round{r}", reshoot=True)
            look = self._look(expected, observed, phase, brick.color, task, turns)
            event["plans"].append({"plan": [s["call"] for s in steps], "proposed": plan,
                                   "steps": steps, "observed": str(observed),
                                   "after": look.failure_type if look.detected else "none",
                                   "look": _look_record(look)})
        if faulty:
            res.rounds, res.recovered = r, not look.detected
        res.events.append(event)

    def _execute(self, plan: list[str]) -> list[dict[str, Any]]:
        """Run a plan's skills in physics until one fails (its report ends the list)."""
        steps = []
        for k, text in enumerate(plan):
            srep = self.ex.run(SkillCall(**_call(text)), k)
            self.res.skills_executed += 1
            steps.append({"call": srep.call, "ok": srep.ok, "message": srep.message})
            if not srep.ok:
                break
        return steps


def run_build(program: BuildProgram, monitor: Monitor | None = None,
              rounds: int = DEFAULT_ROUNDS, lw: LegoWorld | None = None,
              images: Path | None = None, variation: str = "clean") -> BuildResult:
    """Run ``program`` with ``monitor`` (default: the reference recoverer) watching every
    Pick and Place, at scene ``variation`` (ignored when ``lw`` is given: its own level).
    The checks' photos are saved in ``images`` (default: a fresh temporary folder)."""
    import tempfile

    from .monitor import ReferenceMonitor
    from .trials import _world

    if rounds < 0:
        raise ValueError(f"recovery rounds must be 0 or more, got {rounds}")
    t0 = time.perf_counter()
    monitor = monitor or ReferenceMonitor()
    lw = lw or _world(variation)
    images = Path(images) if images else Path(tempfile.mkdtemp(prefix="recovlm-build-"))
    with damped_fingers(lw):
        res = Build(program, monitor, rounds, lw, images).run()
    res.cost_usd = round(res.cost_usd, 6)
    res.wall_s = round(time.perf_counter() - t0, 3)
    return res


def _call(text: str) -> dict[str, Any]:
    from recovlm.skills.verifier import parse_plan

    calls = parse_plan(text)
    return calls[0].model_dump() if calls else {"skill": Skill.UNKNOWN, "text": text}


def summarize_builds(results: list[BuildResult]) -> dict[str, Any]:
    """Rates with Wilson intervals: completed builds, injected failures detected and
    recovered, false alarms over the clean checks; means of rounds and skills."""
    from recovlm.eval.stats import summarize_metric

    n = len(results)
    per_type: dict[str, dict[str, int]] = {}
    for r in results:
        row = per_type.setdefault(r.program.failure.value, {"n": 0, "completed": 0,
                                                            "detected": 0, "recovered": 0})
        row["n"] += 1
        row["completed"] += r.completed
        row["detected"] += r.detected
        row["recovered"] += r.recovered
    clean = sum(r.clean_checks for r in results)
    alarms = sum(r.false_alarms for r in results)
    fa = [1.0] * alarms + [0.0] * (clean - alarms)
    rec = [r for r in results if r.detected]
    return {
        "episodes": n,
        "metrics": {
            "completed": summarize_metric("success", [float(r.completed) for r in results]),
            "detection": summarize_metric("detection", [float(r.detected) for r in results]),
            "recovered": summarize_metric("recovered", [float(r.recovered) for r in results]),
            "false_alarm": summarize_metric("false_alarm", fa),
            "rounds_to_recover": summarize_metric(
                "rounds", [float(r.rounds) for r in rec if r.recovered]),
            "skills_executed": summarize_metric("skills", [float(r.skills_executed)
                                                           for r in results]),
            "model_calls": summarize_metric("calls", [float(r.model_calls) for r in results]),
            "cost_usd": summarize_metric("cost", [r.cost_usd for r in results]),
        },
        "false_alarms": alarms, "clean_checks": clean, "per_failure_type": per_type,
        "wall_s_per_build": round(float(np.mean([r.wall_s for r in results])), 2) if n else None,
    }


def build_record(index: int, r: BuildResult, monitor: Monitor) -> dict[str, Any]:
    """One build as ``episodes.jsonl`` holds it (:class:`.build_kind.BuildRecord`): the
    monitor, the rates as ``metrics``, and the result as it is."""
    import json

    return {"task": "lego-build", "policy": monitor.name, "strategy": monitor.strategy,
            "model": monitor.model, "episode": index,
            "metrics": {"completed": float(r.completed), "detection": float(r.detected),
                        "recovered": float(r.recovered), "false_alarms": r.false_alarms,
                        "rounds": r.rounds, "skills_executed": r.skills_executed,
                        "model_calls": r.model_calls, "cost_usd": r.cost_usd},
            **json.loads(r.model_dump_json())}


def print_builds(summary: dict[str, Any], console) -> None:
    """The build summary as a table: per failure type, then the rates."""
    from rich.table import Table

    model = f" model={summary['model']} strategy={summary['strategy']}" if summary.get("model") else ""
    t = Table(title=f"lego-build | policy={summary['policy']}{model} | variation="
                    f"{summary.get('variation', 'clean')} | {summary['episodes']} builds of "
                    f"{summary['bricks']} bricks, up to {summary['rounds']} recovery rounds")
    for col in ("injected failure", "builds", "detected", "recovered", "completed"):
        t.add_column(col)
    for f, row in summary["per_failure_type"].items():
        t.add_row(f, str(row["n"]), f"{row['detected']}/{row['n']}",
                  f"{row['recovered']}/{row['n']}", f"{row['completed']}/{row['n']}")
    console.print(t)
    m = summary["metrics"]
    fa, rounds = m["false_alarm"], m["rounds_to_recover"]
    console.print(
        f"completed {m['completed']['count']}/{m['completed']['n']} "
        f"[{m['completed']['ci95'][0]:.2f}, {m['completed']['ci95'][1]:.2f}]; false alarms "
        f"{summary['false_alarms']}/{summary['clean_checks']} clean checks "
        f"[{fa['ci95'][0]:.2f}, {fa['ci95'][1]:.2f}]; rounds to recover "
        + (f"{rounds['mean']:.2f}" if rounds["n"] else "-")
        + f"; skills per build {m['skills_executed']['mean']:.1f}; model calls "
        f"{m['model_calls']['mean']:.1f}, cost ${m['cost_usd']['mean']:.4f} per build")
