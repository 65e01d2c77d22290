"""The generator makes each failure physically, and its ground truth agrees with physics."""

from collections import Counter

import numpy as np
from PIL import Image

from recovlm.skills.failures import FailureType
from recovlm.skills.state import Slot
from recovlm.tasklevel.trials import Trial, generate_trial


def _check_physics(phys: dict, state) -> None:
    bricks = phys["bricks"]
    held = [b for b in bricks if b["held"]]
    assert Counter(b["color"] for b in held) == Counter(state.held_colors())
    for b in held:
        assert b["near_gripper_m"] < 0.05
    if held:  # the top one is between the fingers
        assert any(b["finger_contact"] for b in held)
    plate = [b for b in bricks if b["on_plate"]]
    assert len(plate) == len(state.structure)
    for sb in state.structure:
        match = [b for b in plate if b["color"] == sb.color
                 and (b["slot"]["x"], b["slot"]["y"]) == (sb.slot.x, sb.slot.y)]
        assert match, f"no physical {sb.describe()}"
        b = match[0]
        if sb.tilted:
            assert b["tilt_deg"] > 45
        else:
            assert b["tilt_deg"] < 5
            assert Slot(**b["slot"]) == sb.slot
    pick = Counter(b["color"] for b in bricks if b["in_pickup"])
    assert pick == Counter(b.color for b in state.pickup_area)


def test_every_failure_type_is_produced_and_agrees_with_physics(subset):
    seen = set()
    for t in subset:
        seen.add(t.failure)
        _check_physics(t.physical, t.state)
        _check_physics(t.physical_reference, t.reference_state)
        assert t.reference.matches(t.reference_state)
        assert t.reference.matches(t.state) == (t.failure is FailureType.NONE)
        if t.failure is FailureType.FAIL_TO_PICK:
            assert t.physical["gripper_opening"] > 0.6  # closed on nothing
    assert seen == set(FailureType)


def test_ground_truth_round_trip_and_images(subset, trials_root):
    t = subset[0]
    again = generate_trial(t.suite, t.structure_set, t.failure, t.seed, root=trials_root)
    assert again == t  # read back from the cache unchanged
    meta = (trials_root / t.suite / t.structure_set / t.failure.value / "seed0" / "trial.json")
    assert Trial.model_validate_json(meta.read_text()) .state == t.state
    for tr in subset:
        ref, obs = (np.asarray(Image.open(p)) for p in tr.image_paths())
        assert ref.shape == obs.shape == (480, 640, 3)
        differs = np.abs(ref.astype(int) - obs.astype(int)).max(axis=2) > 30
        if tr.failure is FailureType.NONE:
            assert differs.sum() < 50
        else:
            assert differs.sum() > 300, tr.id


def test_seeds_vary_the_scene(trials_root):
    a = generate_trial("lego-pick", "single", "pick_wrong_color", 0, root=trials_root)
    b = generate_trial("lego-pick", "single", "pick_wrong_color", 1, root=trials_root)
    assert a.scene["light_pos"] != b.scene["light_pos"]
    pa = [x["pos"] for x in a.physical["bricks"] if x["in_pickup"]]
    pb = [x["pos"] for x in b.physical["bricks"] if x["in_pickup"]]
    assert pa != pb
