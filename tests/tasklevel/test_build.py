"""Monitored builds: a program run by the arm, a failure injected physically, seen and
recovered by the reference recoverer, the finished structure checked on the physics."""

import json

import pytest
from typer.testing import CliRunner

from recovlm.cli import app
from recovlm.skills.failures import FAILURE_IDS
from recovlm.tasklevel.build import COLUMNS, make_program, run_build
from tests.conftest_servers import Reply, chat_reply


def test_programs_are_seeded_supported_and_cover_every_failure_type():
    progs = [make_program(s) for s in range(16)]
    assert make_program(3) == make_program(3)
    assert {p.failure.value for p in progs} == set(FAILURE_IDS)
    for p in progs:
        colors = [b.color for b in p.bricks]
        assert len(set(colors)) == len(colors) == 3  # distinct: one target colour per step
        slots = {(b.slot.x, b.slot.level) for b in p.bricks}
        for b in p.bricks:
            assert b.slot.x in COLUMNS and b.slot.y == 0
            assert b.slot.level == 0 or (b.slot.x, b.slot.level - 1) in slots  # supported
        assert p.mat.count(p.bricks[p.failure_brick].color) == 3  # a spare for a recovery
    with pytest.raises(ValueError, match="a build has 1 to 4 bricks, got 5"):
        make_program(0, n_bricks=5)
    with pytest.raises(ValueError, match="build seeds are non-negative"):
        make_program(-1)


@pytest.mark.parametrize("seed", [6, 7])  # place_wrong_position, collapse
def test_an_injected_place_failure_is_seen_recovered_and_the_build_completed(seed):
    p = make_program(seed)
    r = run_build(p)
    injected = [e for e in r.events if e["injected"]]
    assert len(injected) == 1 and injected[0]["injected"] == p.failure.value
    assert not injected[0]["skill_ok"]  # the fault really changed the scene
    assert injected[0]["detected"] == p.failure.value
    assert r.detected and r.recovered and r.rounds == 1
    assert r.completed and r.differences == []
    assert r.false_alarms == 0 and r.checks == 2 * len(p.bricks)
    assert r.skills_executed > 4 * len(p.bricks)  # the program plus the recovery plan


def test_without_recovery_rounds_the_failure_stays_and_the_build_fails():
    p = make_program(4)  # fail_to_place: the brick stays in the hand
    r = run_build(p, rounds=0)
    assert r.detected and not r.recovered and not r.completed
    assert any("missing" in d or "should hold" in d for d in r.differences)


def test_cli_lego_build_writes_records_and_a_vlm_needs_a_model(tmp_path):
    runner = CliRunner()
    out = tmp_path / "b"
    res = runner.invoke(app, ["run", "lego-build", "--episodes", "1", "--seed", "5",
                              "--out", str(out)])
    assert res.exit_code == 0, res.output
    rec = json.loads((out / "episodes.jsonl").read_text().splitlines()[0])
    assert rec["task"] == "lego-build" and rec["seed"] == 5
    assert rec["metrics"]["completed"] == 1.0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["metrics"]["completed"]["count"] == 1
    res = runner.invoke(app, ["run", "lego-build", "--policy", "vlm", "--out",
                              str(tmp_path / "v")])
    assert res.exit_code != 0 and "--policy vlm needs --vlm" in res.output
    res = runner.invoke(app, ["run", "lego-build", "--sampling", "greedy", "--out",
                              str(tmp_path / "s")])
    assert res.exit_code != 0 and "--sampling applies to --policy vlm only" in res.output


def _stand_in(looks):
    """A model behind the stand-in server: the k-th conversation (a system message and the
    first question with the two images) answers with looks[k] = (detected, type, plan)."""
    count = {"looks": -1}

    def answer(req):
        msgs = req.json["messages"]
        if len(msgs) == 2:
            count["looks"] += 1
        detected, ftype, plan = looks[min(count["looks"], len(looks) - 1)]
        last = json.dumps(msgs[-1]["content"])
        if "Which of these failure types" in last:
            return chat_reply(json.dumps({"failure_type": ftype}))
        if "Summarize your answers as a JSON object" in last:
            return chat_reply(json.dumps({"detected": detected, "reason": ftype, "plan": plan}))
        return chat_reply(f"Yes: {ftype}." if detected else "No, it matches the reference.")
    return answer


def _image_urls(body):
    return [p["image_url"]["url"] for m in body["messages"] if isinstance(m["content"], list)
            for p in m["content"] if p.get("type") == "image_url"]


def test_a_vlm_monitor_over_http_watches_a_build_and_its_plan_is_executed(tmp_path,
                                                                          openai_server):
    """The VLM recoverer as the build's monitor, through the openai SDK and a local server
    that speaks the wire format: a false alarm on the clean pick (an empty plan, then a second
    look), the injected wrong-position place seen, its plan executed by the arm, a look
    again; the structure checked on the physics; every request counted with its cost."""
    from recovlm.eval.outdir import OutputDirError
    from recovlm.tasklevel.build_kind import run_builds
    from recovlm.tasklevel.monitor import make_monitor

    openai_server.default = _stand_in([
        (True, "fail_to_pick", []), (False, "none", []),
        (True, "place_wrong_position", ["Pick", "Place"]), (False, "none", [])])
    from recovlm.vlm.options import ModelOptions

    monitor = make_monitor("vlm", "original",
                           ModelOptions(spec="openai:gpt-4o", base_url=openai_server.url + "/v1"))
    out = tmp_path / "b"
    s = run_builds([6], out, n_bricks=1, monitor=monitor)  # seed 6: place_wrong_position
    rec = json.loads((out / "episodes.jsonl").read_text().splitlines()[0])
    assert rec["policy"] == "vlm" and rec["model"] == "openai:gpt-4o"
    assert rec["completed"] and rec["detected"] and rec["recovered"] and rec["rounds"] == 1
    assert rec["false_alarms"] == 1 and rec["clean_checks"] == 1
    assert rec["record_kind"] == "build"  # a layout of its own: the build's checks as events
    pick, place = rec["events"]
    assert pick["plans"][0]["plan"] == [] and pick["plans"][0]["after"] == "none"
    assert place["injected"] == "place_wrong_position" and not place["skill_ok"]
    assert [x["call"] for x in place["plans"][0]["steps"]] == ["Pick", "Place"]
    assert all(x["ok"] for x in place["plans"][0]["steps"])
    firsts = [r.json for r in openai_server.requests if len(r.json["messages"]) == 2]
    assert len(firsts) == 4 and all(len(_image_urls(b)) == 2 for b in firsts)
    a, b = _image_urls(firsts[0])  # clean level, clean pick: the two photos are the same
    assert a == b
    a, b = _image_urls(firsts[2])  # the faulty place: expected and observed differ
    assert a != b
    assert "place the" in json.dumps(firsts[2]["messages"][1]) and "Lego model of 1 brick (yellow on the baseplate)" \
        in json.dumps(firsts[2]["messages"][1])
    assert rec["model_calls"] == len(openai_server.requests) == 4 * 2  # question, summary
    assert rec["cost_usd"] > 0 and s["metrics"]["model_calls"]["mean"] == 8
    assert not any("Which of these failure types" in json.dumps(b) for b in openai_server.bodies)
    assert place["detected"] == "unnamed" and place["look"]["reason"] == "place_wrong_position"
    assert s["metrics"]["false_alarm"]["count"] == 1 and len(s["metrics"]["false_alarm"]["ci95"]) == 2
    n = len(openai_server.requests)  # a resume runs nothing that is logged
    again = run_builds([6], out, n_bricks=1, monitor=monitor, resume=True)
    assert len(openai_server.requests) == n and again["metrics"] == s["metrics"]
    with pytest.raises(FileExistsError, match="pass --resume"):
        run_builds([6], out, n_bricks=1, monitor=monitor)
    with pytest.raises(OutputDirError):
        run_builds([6], out, n_bricks=1, resume=True)  # the reference monitor: another run


def test_cli_lego_build_with_a_vlm_stops_on_an_auth_error_and_says_how_to_resume(
        tmp_path, openai_server):
    openai_server.default = Reply(401, {"error": {"message": "bad key", "type": "invalid_request_error"}})
    res = CliRunner().invoke(app, ["run", "lego-build", "--policy", "vlm", "--vlm",
                                   "openai:test-model", "--base-url", openai_server.url + "/v1",
                                   "--episodes", "1", "--out", str(tmp_path / "a")])
    assert res.exit_code != 0 and "rerun with --resume" in res.output
    assert not (tmp_path / "a" / "episodes.jsonl").exists() or \
        not (tmp_path / "a" / "episodes.jsonl").read_text()


def test_varied_build_photos_are_never_identical_and_the_same_seed_gives_the_same_scene():
    """At mild the observed photo of a check is another photo of the same scene (light and
    camera nudged, fresh sensor noise): never pixel-identical to the expected one, close to
    it, and the camera goes back after it; the same seed gives the same scene and photos.
    At clean the two photos of a check are identical."""
    import tempfile

    import numpy as np
    from PIL import Image

    from recovlm.tasklevel.build import Build
    from recovlm.tasklevel.monitor import ReferenceMonitor
    from recovlm.tasklevel.trials import _world

    def shots(level, seed):
        lw = _world(level)
        b = Build(make_program(seed, 1), ReferenceMonitor(), 1, lw, tempfile.mkdtemp())
        pose = lw.world.model.cam_pos.copy()
        paths = [b.photos.shoot("pick", "e", reshoot=False),
                 b.photos.shoot("pick", "o", reshoot=True)]
        assert np.array_equal(lw.world.model.cam_pos, pose)  # the camera went back
        return b.photos.scene, [np.asarray(Image.open(p)).astype(int) for p in paths]

    scene, (e, o) = shots("mild", 3)
    assert scene["variation"]["level"] == "mild"
    assert not np.array_equal(e, o) and np.abs(e - o).mean() < 12  # same scene, other photo
    scene2, (e2, o2) = shots("mild", 3)
    assert scene2 == scene and np.array_equal(e2, e) and np.array_equal(o2, o)
    scene4, (e4, _) = shots("mild", 4)
    assert scene4 != scene and not np.array_equal(e4, e)
    _, (ce, co) = shots("clean", 3)
    assert np.array_equal(ce, co)


def test_the_build_task_in_words_names_the_structure_and_the_step():
    from recovlm.skills.state import PlacedBrick, Slot
    from recovlm.tasklevel.monitor import build_task, describe_bricks

    bricks = [PlacedBrick(color="red", slot=Slot(x=1, y=0, level=0)),
              PlacedBrick(color="green", slot=Slot(x=1, y=0, level=1)),
              PlacedBrick(color="blue", slot=Slot(x=3, y=0, level=0))]
    assert describe_bricks(bricks) == ("red on the baseplate, green on the red brick, "
                                       "blue on the baseplate")
    text = build_task(bricks, "pick", "green")
    assert text.startswith("The robot is building a Lego model of 3 bricks (red on")
    assert "pick up exactly one green brick" in text and "{" not in text
    assert "place the blue brick it holds" in build_task(bricks, "place", "blue")
    with pytest.raises(ValueError, match="checks pick and place steps, not 'move'"):
        build_task(bricks, "move", "red")
    with pytest.raises(ValueError, match="recovery rounds must be 0 or more"):
        run_build(make_program(0), rounds=-1)


def test_a_sweep_runs_lego_build_cells_and_resumes_them(tmp_path):
    """``tasks: [lego-build]`` in a sweep config: builds are jobs of the sweep's executor,
    written by the one log, resumed like episodes, and tabled with their kind's metrics."""
    import json

    from typer.testing import CliRunner

    from recovlm.cli import app
    from recovlm.eval.records import read_episodes

    cfg = tmp_path / "b.yaml"
    cfg.write_text("name: b\nepisodes: 2\nseed: 6\nsave_frames: false\ngroups:\n"
                   "  - tasks: [lego-build]\n    policies: [reference]\n"
                   "    options: {bricks: 1}\n")
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["bench", str(cfg), "--out", str(out)])
    assert res.exit_code == 0, res.output
    cell = out / "lego-build__reference__-__-"
    records = read_episodes(cell / "episodes.jsonl")
    assert sorted((r["episode"], r["seed"]) for r in records) == [(0, 6), (1, 7)]
    summary = json.loads((cell / "summary.json").read_text())
    assert summary["episodes"] == 2 and summary["bricks"] == 1 and summary["task"] == "lego-build"
    assert "Jobs of kind build" in (out / "tables.md").read_text()
    assert "2 builds run" in res.output
    log = cell / "episodes.jsonl"
    log.write_text(log.read_text().splitlines(keepends=True)[0])  # the second build lost
    again = CliRunner().invoke(app, ["bench", str(cfg), "--out", str(out), "--resume"])
    assert again.exit_code == 0, again.output
    assert "1 builds run" in again.output
    assert sorted(r["seed"] for r in read_episodes(log)) == [6, 7]
