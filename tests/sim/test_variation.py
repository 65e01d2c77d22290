"""Scene variation levels: clean is today's scenes bit for bit, mild and hard are seeded,
logged, keep the words of the prompts true, and refuse bad input clearly."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

import recovlm  # noqa: F401  (GL backend before mujoco)
from recovlm.sim.variation import LEVEL_SPECS, SceneVariation, check_level, degrade
from recovlm.tasks.registry import make_task

MOTION = ("target-reach", "target-reach-wide", "rotation", "rotation-wrist", "grasp-1d", "grasp-2d",
          "grasp-3d", "grasp-1d-tape", "grasp-2d-tape", "grasp-3d-tape", "lego-assembly")

#: sha256 (first 16 hex digits) of each task's frames at seed 0, after reset and after its
#: first action, rendered by the main branch before variation levels existed: clean must
#: reproduce them bit for bit (target-reach's and rotation's are now target-reach-wide's and
#: rotation-wrist's, the grasps' the -tape variants'; the paper's target-reach, rotation and
#: drawn-marker grasps are new, their frames recorded when they came). One was regenerated on purpose: grasp-3d's frame after its
#: first move, when the arm's solve left NumPy's BLAS for MuJoCo's routines (the move's last
#: bits, and so its contacts, had depended on the CPU's OpenBLAS kernel; now they do not)
CLEAN_FRAMES = {
    "target-reach": ({"top": "a3feb8719abbc273"}, {"top": "96d3dbd637bf4d15"}),
    "target-reach-wide": ({"top": "dc8b8b1076c589a0"}, {"top": "6a11b6e301a84e27"}),
    "rotation": ({"front": "e70567ae5ce5dc4a"}, {"front": "f88562169fae0b36"}),
    "rotation-wrist": ({"top": "5c011cba71841f16"}, {"top": "066a20d65cdeef31"}),
    "grasp-1d": ({"side": "d4d6dde31d8ff0e1"}, {"side": "a71965e0f48fdac1"}),
    "grasp-2d": ({"side": "cce35f58a3207650"}, {"side": "f26131172087bd9a"}),
    "grasp-3d": ({"side": "8fa8682a89a484fa", "top": "fb3687eae001d08e"},
                 {"side": "f3dbf7477364e86b", "top": "0616e9b182a8988e"}),
    "grasp-1d-tape": ({"side": "d04cb1bf01caece1"}, {"side": "38ef9cd9b8977aaf"}),
    "grasp-2d-tape": ({"side": "1fa67b829ccfcc5f"}, {"side": "709d5b1d54bcb716"}),
    "grasp-3d-tape": ({"side": "8c23fec8974b750e", "top": "5ee30787d848b172"},
                      {"side": "e88185613c94da31", "top": "499e7cb8d6e15e75"}),
    "lego-assembly": ({"side": "179677c1310f1749", "top": "4053b817ffb8cc08"},
                      {"side": "2a4a100d6224b35f", "top": "ef49fba5be9cfbbb"}),
}


#: the same for seed 0's first frame at mild and hard: the measurements of docs/benchmarks.md
#: were taken on these pixels, so a change to them must be deliberate (the last ones: one
#: colour-sharing distractor in every mild scene, and 8 table boxes on target-reach)
VARIED_FRAMES = {
    ("target-reach", "mild"): {"top": "828d8991e6264dad"},
    ("target-reach", "hard"): {"top": "29c82fa4d3706a06"},
    ("target-reach-wide", "mild"): {"top": "e8c50289576aad14"},
    ("target-reach-wide", "hard"): {"top": "f3327c2fb473d741"},
    ("rotation", "mild"): {"front": "8b8f2e7444fbc05d"},
    ("rotation", "hard"): {"front": "ded2e862f1584bf9"},
    ("rotation-wrist", "mild"): {"top": "6459d3f122be4334"},
    ("rotation-wrist", "hard"): {"top": "08e428a057cdfa1e"},
    ("grasp-1d", "mild"): {"side": "f65ba25ae516d295"},
    ("grasp-1d", "hard"): {"side": "77f1839b6e6e9879"},
    ("grasp-2d", "mild"): {"side": "82702392f37e44b5"},
    ("grasp-2d", "hard"): {"side": "b286c0ba20e19c7e"},
    ("grasp-3d", "mild"): {"side": "0c15b9d0006138fb", "top": "8d852d44f88ecad6"},
    ("grasp-3d", "hard"): {"side": "9aebffe81cb9bced", "top": "9b3bae6d7c4f414a"},
    ("grasp-3d-tape", "mild"): {"side": "a1502d26cc945e1f", "top": "0b464ed5648a9829"},
    ("lego-assembly", "mild"): {"side": "95b27404c565f0d2", "top": "3da813cbf1076cb3"},
    ("lego-assembly", "hard"): {"side": "a917585fdcba2b12", "top": "11e0456a8cecf5f7"},
}


def _digest(images: dict[str, np.ndarray]) -> dict[str, str]:
    return {c: hashlib.sha256(im.tobytes()).hexdigest()[:16] for c, im in sorted(images.items())}


@pytest.mark.parametrize("task_id", MOTION)
def test_clean_is_todays_scene_bit_for_bit(task_id):
    task = make_task(task_id)  # clean is the default
    try:
        first = _digest(task.reset(0).images)
        task.step(task.protocol.actions[0])
        after = _digest(task.observe().images)
        assert (first, after) == CLEAN_FRAMES[task_id]
        assert task.scenario["variation"] == {"level": "clean"}
        m = task.world.model
        assert not [m.geom(i).name for i in range(m.ngeom)
                    if m.geom(i).name.startswith(("var_", "distractor_"))]
    finally:
        task.close()


@pytest.mark.parametrize("task_id,level", sorted(VARIED_FRAMES))
def test_varied_frames_are_the_ones_measured(task_id, level):
    task = make_task(task_id, variation=level)
    try:
        assert _digest(task.reset(0).images) == VARIED_FRAMES[(task_id, level)]
    finally:
        task.close()


@pytest.mark.parametrize("task_id,level,seed", [("lego-assembly", "mild", 1),
                                                ("target-reach", "hard", 2)])
def test_culled_surfaces_are_ones_no_camera_sees(task_id, level, seed):
    """The surface boxes left out of an episode's renders change no pixel, after the reset
    and after the arm has moved (it can only hide more of the table)."""
    from recovlm.sim.variation import HIDDEN_GROUP, SURFACE_GROUP

    task = make_task(task_id, variation=level)
    try:
        task.reset(seed)
        m = task.world.model
        culled = [i for i in range(m.ngeom) if m.geom(i).name.startswith("var_")
                  and m.geom_group[i] == HIDDEN_GROUP and m.geom_size[i][0] > 1e-5]
        assert culled, "this seed culls nothing: the test would prove nothing"
        for step in range(2):
            lean = {c: task.world.render(c) for c in task.cameras}
            m.geom_group[culled] = SURFACE_GROUP
            full = {c: task.world.render(c) for c in task.cameras}
            m.geom_group[culled] = HIDDEN_GROUP
            assert all(np.array_equal(lean[c], full[c]) for c in lean)
            task.step(task.protocol.actions[step])
    finally:
        task.close()


def test_segmentation_leaves_the_surfaces_out_and_the_boxes_as_they_were():
    task = make_task("grasp-3d", variation="mild")
    try:
        task.reset(4)
        w = task.world
        assert len(w.segmentation_skip) > 0
        lean = task.bottle_boxes()
        skip, w.segmentation_skip = w.segmentation_skip, np.zeros(0, int)
        full = task.bottle_boxes()
        w.segmentation_skip = skip
        assert lean == full
        groups = w.model.geom_group.copy()
        w.render_geom_ids("top")
        assert np.array_equal(groups, w.model.geom_group)  # the groups are put back
    finally:
        task.close()


@pytest.mark.parametrize("task_id", ["target-reach", "lego-assembly"])
def test_same_seed_same_scene_and_the_log_says_what_varied(task_id):
    a, b = make_task(task_id, variation="hard"), make_task(task_id, variation="hard")
    try:
        img_a = a.reset(5).images
        img_b = b.reset(5).images
        assert all(np.array_equal(img_a[c], img_b[c]) for c in img_a)
        assert a.scenario == b.scenario
        v = a.scenario["variation"]
        assert v["level"] == "hard"
        assert set(v) >= {"lights", "ambient_gain", "cameras", "surfaces", "distractors", "sensor"}
        assert set(v["cameras"]) == set(a.cameras)
        assert 3 <= len(v["distractors"]) <= 4 and all(d["shares"] for d in v["distractors"])
        # another seed is another scene; the same task object gives back the first one again
        other = a.reset(6).images
        assert not all(np.array_equal(other[c], img_a[c]) for c in other)
        again = a.reset(5).images
        assert all(np.array_equal(again[c], img_a[c]) for c in again)
    finally:
        a.close()
        b.close()


@pytest.mark.parametrize("task_id", ["target-reach", "rotation"])
def test_a_level_changes_the_look_not_the_start(task_id):
    clean, mild = make_task(task_id), make_task(task_id, variation="mild")
    try:
        ci, mi = clean.reset(3).images, mild.reset(3).images
        strip = lambda s: {k: v for k, v in s.items() if k != "variation"}  # noqa: E731
        assert strip(clean.scenario) == strip(mild.scenario)
        # the same start (the rotation block may be a little larger or smaller: the hand keeps
        # its gap above it, so only the height follows the block)
        assert np.allclose(clean.world.ee_pos()[:2], mild.world.ee_pos()[:2], atol=1e-6)
        assert abs(clean.world.ee_yaw() - mild.world.ee_yaw()) < 1e-6
        assert all(not np.array_equal(ci[c], mi[c]) for c in ci)
    finally:
        clean.close()
        mild.close()


@pytest.mark.parametrize("task_id", MOTION)
def test_camera_jitter_keeps_every_action_s_image_direction(task_id):
    """The words "up moves towards the top of the image" stay true at hard: the tool's
    projected motion for each action points within 25 degrees of the stated direction."""
    task = make_task(task_id, variation="hard")
    try:
        for seed in (1, 2, 3):
            task.reset(seed)
            w = task.world
            here = w.ee_pos()
            for action, eff in task.effects.items():
                if task.protocol.step_unit == "deg":
                    continue  # rotations: checked by the angle sign below
                for cam, (du, dv) in eff.image_dirs.items():
                    moved = here + 0.01 * np.asarray(eff.translation)
                    d = w.project(cam, moved) - w.project(cam, here)
                    cos = float(d @ np.array([du, dv]) / np.linalg.norm(d))
                    assert cos > np.cos(np.deg2rad(25)), (seed, action, cam, cos)
            if getattr(task, "turns_base", False):  # the marker moves the way its dirs say
                cam = task.cameras[0]
                for action, eff in task.effects.items():
                    u0 = w.project(cam, task.marker_point())[0]
                    task.step(action)
                    du = w.project(cam, task.marker_point())[0] - u0
                    assert np.sign(du) == np.sign(eff.image_dirs[cam][0]), (seed, action, du)
            elif task.protocol.step_unit == "deg":  # rotate-left turns the tool CCW in the image
                cam = task.cameras[0]
                tips = [w.data.geom(f"kve_gripper_tape_{s}").xpos.copy() for s in ("left", "right")]
                before = np.subtract(*[w.project(cam, p) for p in tips])
                task.step("rotate-left")
                tips = [w.data.geom(f"kve_gripper_tape_{s}").xpos.copy() for s in ("left", "right")]
                after = np.subtract(*[w.project(cam, p) for p in tips])
                turn = np.degrees(np.arctan2(-after[1], after[0]) - np.arctan2(-before[1], before[0]))
                assert ((turn + 180) % 360 - 180) > 0
    finally:
        task.close()


def _key_geoms(task) -> list[tuple[str, int, np.ndarray, np.ndarray]]:
    """(name, type, rgba, size) of every key element and named object of a task's scene."""
    m = task.world.model
    names = [m.geom(i).name for i in range(m.ngeom)]
    keys = [n for n in names if n.startswith("kve_") or n in ("cube", "bottle", "block", "brick")]
    return [(n, int(m.geom(n).type[0]), m.geom(n).rgba.copy(), m.geom(n).size.copy()) for n in keys]


@pytest.mark.parametrize("task_id", MOTION)
def test_no_distractor_is_a_key_element_s_twin_unless_it_says_so(task_id):
    task = make_task(task_id, variation="hard")
    try:
        m = task.world.model
        keys = _key_geoms(task)
        for d in task.distractors:
            g = m.geom(f"distractor_{d.name}")
            same_colour = [k for k in keys if np.allclose(k[2][:3], g.rgba[:3], atol=0.05)]
            twins = [k for k in same_colour if k[1] == int(g.type[0])
                     and np.allclose(np.sort(k[3]), np.sort(np.asarray(g.size)), rtol=0.35)]
            if twins:
                assert "shape and colour" in d.shares, (d.name, [k[0] for k in twins])
            assert not any(k[0].startswith("kve_") for k in twins), d.name
    finally:
        task.close()


@pytest.mark.parametrize("task_id", ["target-reach", "rotation", "grasp-2d", "lego-assembly"])
def test_every_mild_scene_has_one_object_of_a_key_element_s_colour(task_id):
    """What makes ``hard`` bite a colour-only reader is an object of a key element's colour;
    ``mild`` places exactly one in every scene, beside one or two that share a shape (or
    nothing). The words still tell it apart: it never has the element's shape too."""
    task = make_task(task_id, variation="mild")
    try:
        declared = {d.name: d for d in task.distractors}
        for seed in range(5):
            task.reset(seed)
            placed = task.scenario["variation"]["distractors"]
            colour = [d for d in placed if declared[d["name"]].shares_colour]
            assert len(colour) == 1, (seed, placed)
            assert colour[0]["shares"].startswith("colour of")
            assert "shape" not in colour[0]["shares"]
            assert 2 <= len(placed) <= 3
    finally:
        task.close()


def test_bad_levels_are_refused_by_name():
    with pytest.raises(ValueError, match="unknown variation level 'foggy'; choose one of clean, mild, hard"):
        make_task("target-reach", variation="foggy")
    assert check_level(None) == "clean"


def test_sensor_is_seeded_and_clean_passes_frames_through():
    img = np.full((48, 64, 3), 128, np.uint8)
    img[10:20, 10:30] = (200, 30, 30)
    sv = SceneVariation("hard")
    a = sv.sensor({"top": img}, seed=4, step=2)["top"]
    b = sv.sensor({"top": img}, seed=4, step=2)["top"]
    c = sv.sensor({"top": img}, seed=4, step=3)["top"]
    assert np.array_equal(a, b) and not np.array_equal(a, c) and not np.array_equal(a, img)
    clean = SceneVariation("clean")
    frames = {"top": img}
    assert clean.sensor(frames, 4, 2) is frames
    # a stronger sensor leaves the frame further from the truth
    def noise(sigma):
        return np.random.default_rng(1).normal(0, sigma, img.shape).round().astype(np.int16)
    err_mild = np.abs(degrade(img, 0.3, 90, noise(LEVEL_SPECS["mild"].noise_sigma)).astype(int) - img).mean()
    err_hard = np.abs(degrade(img, 1.0, 45, noise(LEVEL_SPECS["hard"].noise_sigma)).astype(int) - img).mean()
    assert 0 < err_mild < err_hard
    grey = {"top": np.full((200, 200, 3), 128, np.uint8)}
    hard = SceneVariation("hard")
    noisy = hard.sensor(grey, 3, 0)["top"].astype(float)
    assert (noisy.std(axis=(0, 1)) > 0.5).all()  # every channel (JPEG smooths some of it away)
    pos, neg = hard._noise_bank(3, 0, (200, 200, 3))
    bank = pos.astype(np.int16) - neg
    assert np.allclose(bank.std(axis=(0, 1, 2)), LEVEL_SPECS["hard"].noise_sigma, atol=0.1)
    assert not (pos.astype(bool) & neg.astype(bool)).any()  # a pixel's noise is in one part


def test_split_noise_gives_the_pixels_of_a_signed_add():
    """The sensor adds its noise as two saturating uint8 fields (faster); at the clipping
    edges and in between that must be the signed add, pixel for pixel."""
    rng = np.random.default_rng(8)
    img = rng.integers(0, 256, (60, 80, 3), dtype=np.uint8)
    img[:10], img[10:20] = 255, 0  # saturation both ways
    signed = rng.normal(0, 40, img.shape).round().astype(np.int16)
    signed[0, 0, 0], signed[15, 0, 0] = 300, -300
    pos, neg = np.clip(signed, 0, 255).astype(np.uint8), np.clip(-signed, 0, 255).astype(np.uint8)
    for sigma, quality in ((0.0, 100), (0.8, 60)):
        assert np.array_equal(degrade(img, sigma, quality, signed),
                              degrade(img, sigma, quality, (pos, neg)))
    assert not np.array_equal(degrade(img, 0.0, 100, (pos, neg)), img)


def test_gymnasium_make_takes_a_level():
    import gymnasium

    env = gymnasium.make("recovlm/Rotation-v0", variation="hard")
    try:
        obs, info = env.reset(seed=3)
        assert info["scenario"]["variation"]["level"] == "hard"
        assert obs["front"].shape == (480, 640, 3)
    finally:
        env.close()


@pytest.mark.parametrize("task_id", ["grasp-1d", "grasp-3d"])
def test_hard_scenes_stay_solvable(task_id):
    """The grasp's pre-grasp pose is defined in the (jittered) images: a controller that
    reaches it still grasps the bottle at hard, whatever the distractors."""
    from recovlm.tasks.grasp import HORIZONTAL

    task = make_task(task_id, variation="hard")
    try:
        for seed in (11, 12):
            task.reset(seed)
            task.world.teleport_ee(task._pregrasp, HORIZONTAL)
            task.world.settle()
            task.done = True
            events = task.finish()
            assert task.metrics()["success"] == 1.0, events
    finally:
        task.close()
