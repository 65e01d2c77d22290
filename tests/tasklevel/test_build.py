"""Monitored builds: a program run by the arm, a failure injected physically, seen and
recovered by the reference recoverer, the finished structure checked on the physics."""

import json

import pytest
from typer.testing import CliRunner

from recovlm.cli import app
from recovlm.skills.failures import FAILURE_IDS
from recovlm.tasklevel.build import COLUMNS, make_program, run_build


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


def test_cli_lego_build_writes_records_and_refuses_a_vlm(tmp_path):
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
    assert res.exit_code != 0 and "lego-build runs with --policy reference" in res.output
