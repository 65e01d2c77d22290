"""The six skills executed by the simulated arm: bricks really move, preconditions are checked
against the scene, and the physical outcome (R) agrees with the verifier's prediction."""

import json
from pathlib import Path

import numpy as np
import pytest

from recovlm.skills.verifier import verify_plan
from recovlm.tasklevel import scenes
from recovlm.tasklevel.execution import (HALF_STUD, ExecutionResult, execute_cached,
                                         execute_plan, location_pose)
from recovlm.tasklevel.kind import run_suite
from recovlm.tasklevel.trials import generate_trial


@pytest.fixture(scope="module")
def trial(trials_root):
    def get(suite, sset, failure, seed=0):
        return generate_trial(suite, sset, failure, seed, root=trials_root)
    return get


def _bricks(res: ExecutionResult, color: str) -> list[dict]:
    return [b for b in res.final_bricks if b["color"] == color]


def _at_slot(b: dict, slot) -> bool:
    return float(np.linalg.norm(np.array(b["pos"]) - scenes.slot_center(slot))) <= HALF_STUD


def test_pick_lifts_one_brick_of_the_target_colour_off_the_mat(trial):
    t = trial("lego-pick", "single", "fail_to_pick")
    res = execute_plan(t, ["Pick"])
    assert [s.ok for s in res.skills] == [True]
    held = [b for b in res.final_bricks if b["held"]]
    assert [b["color"] for b in held] == ["green"]
    assert held[0]["pos"][2] > 0.08  # lifted: bricks on the mat sit at z = 9.6 mm
    assert held[0]["finger_contact"]  # in the fingers, not only welded
    assert res.recovered and res.predicted and res.agree
    # the other bricks on the mat stayed where they were
    on_mat = [b for b in res.final_bricks if b["in_pickup"]]
    assert len(on_mat) == len(t.physical["bricks"]) - 1


def test_discard_then_pick_replaces_two_held_bricks_by_one(trial):
    t = trial("lego-pick", "stack", "pick_multiple_wrong_color")
    plan = ["Move to discard location", "Place", "Move to pickup location", "Pick"]
    res = execute_plan(t, plan)
    assert all(s.ok for s in res.skills), [s.message for s in res.skills]
    tray = [b for b in res.final_bricks if abs(b["pos"][0] - scenes.DISCARD_CENTER[0]) < 0.07
            and abs(b["pos"][1] - scenes.DISCARD_CENTER[1]) < 0.07 and b["pos"][2] < 0.05]
    assert sorted(b["color"] for b in tray) == ["blue", "green"]  # both fell into the tray
    assert [b["color"] for b in res.final_bricks if b["held"]] == ["green"]
    assert res.recovered and res.agree


def test_pick_off_the_structure_and_place_on_the_studs(trial):
    t = trial("lego-place", "stack", "place_wrong_position")
    res = execute_plan(t, ["Pick", "Place"])
    assert all(s.ok for s in res.skills)
    assert res.skills[0].effect == {"skill": "pick", "take_from": "structure", "take_index": 1}
    green = _bricks(res, "green")
    target = t.reference.structure[-1].slot  # (0, 0, level 1), on the yellow brick
    seated = [b for b in green if b["on_plate"]]
    assert len(seated) == 1 and _at_slot(seated[0], target) and seated[0]["tilt_deg"] < 5
    assert not any(b["on_plate"] and b["slot"] == {"x": 1, "y": 0, "level": 0}
                   for b in res.final_bricks)  # the wrong position is empty again
    assert res.recovered and res.agree


def test_sweep_clears_the_fallen_brick_and_leaves_its_support(trial):
    t = trial("lego-place", "staircase", "collapse")
    res = execute_plan(t, ["Sweep away"])
    assert res.skills[0].ok, res.skills[0].message
    assert not any(b["on_plate"] for b in _bricks(res, "green"))
    for pb in t.reference.structure[:-1]:  # blue and red stay seated where they were
        b = [x for x in _bricks(res, pb.color) if x["on_plate"]]
        assert len(b) == 1 and _at_slot(b[0], pb.slot) and b[0]["tilt_deg"] < 5
    assert not res.recovered and not res.predicted and res.agree  # the green is still missing
    full = execute_plan(t, ["Sweep away", "Move to pickup location", "Pick",
                            "Move to place location", "Place"])
    assert full.recovered and full.predicted


def test_preconditions_are_checked_on_the_scene_and_nothing_moves(trial):
    t = trial("lego-place", "single", "place_wrong_color")
    res = execute_plan(t, ["Sweep away", "Pick"])  # the red brick is upright: no sweep
    assert [s.precondition for s in res.skills] == ["tilted_block_present"]
    assert "upright wrong block" in res.skills[0].message
    assert res.skills[0].moves == 0
    red = [b for b in _bricks(res, "red") if b["on_plate"]]
    assert len(red) == 1 and _at_slot(red[0], t.reference.structure[-1].slot)
    res = execute_plan(trial("lego-place", "single", "collapse"), ["Place"])
    assert res.skills[0].precondition == "block_held"
    res = execute_plan(trial("lego-pick", "single", "fail_to_pick"),
                       ["Move to discard location", "Pick"])
    assert res.skills[0].ok and res.skills[1].precondition == "at_pickup_location"
    res = execute_plan(t, ["Dance a jig"])
    assert res.skills[0].precondition == "known_skill" and not res.recovered


def test_wrong_plans_fail_in_physics_as_the_verifier_says(trial):
    t = trial("lego-place", "stack", "place_wrong_color")
    bad = ["Move to pickup location", "Pick", "Move to place location", "Place"]
    res = execute_plan(t, bad)
    assert res.skills[-1].precondition == "place_position_free"
    assert not res.recovered and not res.predicted and res.agree
    assert any("blue" in d for d in res.differences)  # the wrong brick is still there


def test_executor_and_verifier_share_one_semantics(trial):
    """After a whole plan the scene read back equals the verifier's final symbolic state."""
    t = trial("lego-place", "staircase", "place_wrong_color")
    plan = ["Pick", "Move to discard location", "Place", "Move to pickup location", "Pick",
            "Move to place location", "Place"]
    res = execute_plan(t, plan)
    verdict = verify_plan(t.state, plan, t.reference)

    def struct(s):
        return sorted((b.color, b.slot.x, b.slot.y, b.slot.level, b.tilted) for b in s.structure)
    assert struct(res.final_state) == struct(verdict.final_state)
    assert res.final_state.held_colors() == verdict.final_state.held_colors()
    assert sorted(b.color for b in res.final_state.pickup_area) == sorted(
        b.color for b in verdict.final_state.pickup_area)
    assert res.recovered and verdict.viable


def test_execution_is_cached_per_trial_and_plan(trial):
    t = trial("lego-place", "single", "fail_to_place")
    a = execute_cached(t, ["Place"])
    files = list((__import__("pathlib").Path(t.folder) / "executions").glob("*.json"))
    assert files and a.recovered
    b = execute_cached(t, "1. Place")  # the same skill calls: read back
    assert b.model_dump() == a.model_dump()


def test_location_pose_rejects_an_unknown_location():
    with pytest.raises(ValueError, match="no pose for location 'home'"):
        location_pose("home", scenes.Slot(x=0, y=0))


def test_suite_records_r_and_agreement_with_the_reference_recoverer(tmp_path, trials_root):
    from recovlm.tasklevel.reference_recoverer import ReferencePolicy

    summary = run_suite("lego-place", ReferencePolicy(), seeds=1, seed=0, out=tmp_path,
                        trials_root=trials_root, structure_sets=["single"])
    recs = [json.loads(x) for x in (tmp_path / "episodes.jsonl").read_text().splitlines()]
    assert {r["failure_type"] for r in recs} >= {"collapse", "none"}
    for r in recs:
        assert r["metrics"]["recovered"] == 1.0, r["grading"]["execution"]
        assert r["metrics"]["agreement"] == 1.0
        ex = r["grading"]["execution"]["executions"][0]
        assert ex["label"] == "initial" and ex["plan"] == [
            s["call"] for s in ex["skills"]]
    assert summary["metrics"]["recovered"]["count"] == 4
    assert summary["disagreements"] == []
    rows = {r["failure_type"]: r for r in summary["per_failure_type"]}
    assert rows["collapse"]["recovered"] == 1
    nothing = run_suite("lego-place", ReferencePolicy(), seeds=1, out=tmp_path / "n",
                        trials_root=trials_root, structure_sets=["single"], execute=False)
    assert nothing["per_failure_type"][0]["recovered"] is None


def test_a_vlm_recoverer_over_http_has_each_plan_executed(tmp_path, trials_root, openai_server):
    """The VLM recoverer through the openai SDK and a local server: its first plan misses a
    precondition (R 0, as the verifier predicts), the replanned one rebuilds the structure in
    physics (R after replanning 1)."""
    from recovlm.tasklevel.vlm_recoverer import VLMRecoverer
    from recovlm.vlm import factory

    bad = ["Place"]
    good = ["Sweep away", "Move to pickup location", "Pick", "Move to place location", "Place"]
    openai_server.push("Yes, the green brick fell over.",
                       json.dumps({"detected": True, "reason": "fell", "plan": bad}),
                       json.dumps({"failure_type": "collapse"}),
                       json.dumps({"detected": True, "reason": "fell", "plan": good}))
    client = factory.make_client("openai:test-model", base_url=openai_server.url + "/v1")
    rec = VLMRecoverer(client, strategy="original", replan_rounds=1)
    run_suite("lego-place", rec, seeds=1, out=tmp_path, trials_root=trials_root,
              structure_sets=["stack"], failures=["collapse"])
    r = json.loads((tmp_path / "episodes.jsonl").read_text().splitlines()[0])
    ex = r["grading"]["execution"]["executions"]
    assert [e["label"] for e in ex] == ["initial", "replan 1"]
    assert ex[0]["skills"][0]["message"].startswith("Place needs a block in the gripper")
    assert r["metrics"]["recovered"] == 0.0 and r["metrics"]["recovered_verified"] == 1.0
    assert r["metrics"]["planning"] == 0.0 and r["metrics"]["agreement"] == 1.0


def test_workers_execute_the_same_plans_as_the_parent(tmp_path, trials_root):
    from recovlm.tasklevel.reference_recoverer import ReferencePolicy

    kw = dict(seeds=1, seed=3, trials_root=trials_root, structure_sets=["single"],
              failures=["fail_to_place", "place_wrong_color"])
    one = run_suite("lego-place", ReferencePolicy(), out=tmp_path / "one", execute=True, **kw)
    import shutil
    for r in (tmp_path / "one" / "episodes.jsonl").read_text().splitlines():
        folder = __import__("pathlib").Path(json.loads(r)["images"]["reference"]).parent
        shutil.rmtree(folder / "executions")  # so the workers really execute them again
    two = run_suite("lego-place", ReferencePolicy(), out=tmp_path / "two", workers=2, **kw)

    def recs(d):
        return [json.loads(x) for x in (tmp_path / d / "episodes.jsonl").read_text().splitlines()]
    a, b = recs("one"), recs("two")
    assert [r["trial"] for r in a] == [r["trial"] for r in b]
    assert [r["metrics"] for r in a] == [r["metrics"] for r in b]
    assert [r["grading"]["execution"]["executions"][0]["differences"] for r in a] == \
        [r["grading"]["execution"]["executions"][0]["differences"] for r in b]
    assert one["metrics"]["recovered"] == two["metrics"]["recovered"]
    with pytest.raises(ValueError, match="workers must be a positive whole number"):
        run_suite("lego-place", ReferencePolicy(), out=tmp_path / "z", workers=0, **kw)


def test_report_shows_r_and_a_gif_of_the_executed_plan(tmp_path):
    import imageio.v3 as iio

    from recovlm.eval.report import write_report
    from recovlm.tasklevel.reference_recoverer import ReferencePolicy

    cell = tmp_path / "cell"
    trials_root = tmp_path / "trials"  # its own: no other test has executed its plans
    run_suite("lego-place", ReferencePolicy(), seeds=1, out=cell, trials_root=trials_root,
              structure_sets=["single"], failures=["collapse"])
    rec = json.loads((cell / "episodes.jsonl").read_text().splitlines()[0])
    folder = Path(rec["images"]["reference"]).parent
    assert list((folder / "executions").glob("*.gif"))  # made by the run, as it executed
    import recovlm.tasklevel.execution as execution

    with pytest.MonkeyPatch.context() as mp:  # the report copies it: no plan runs again
        mp.setattr(execution, "execute_plan", lambda *a, **k: pytest.fail("the plan ran again"))
        html, _ = write_report(tmp_path)
    gifs = list((tmp_path / "report_assets").glob("*_exec.gif"))
    assert len(gifs) == 1  # the one collapse trial
    frames = iio.imread(sorted(gifs)[0], index=None)
    assert len(frames) >= 4 and np.abs(frames[0].astype(int) - frames[-1].astype(int)).mean() > 1
    text = (tmp_path / "report_cells" / "cell.html").read_text()
    assert "first plan executed: R 1" in text and "executed (initial)" in text
    # an execution cached before runs kept GIFs: the report runs it once, and keeps the GIF
    before = gifs[0].read_bytes()
    for g in (folder / "executions").glob("*.gif"):
        g.unlink()
    gifs[0].unlink()
    write_report(tmp_path)
    assert list((folder / "executions").glob("*.gif")) and gifs[0].is_file()

    def no_physics(*a, **k):
        raise AssertionError("the plan ran again")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(execution, "execute_plan", no_physics)
        write_report(tmp_path)
    assert gifs[0].read_bytes() == before
