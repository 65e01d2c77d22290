"""``--monitor vlm|oscillation|none`` over a base policy that fails at seeded steps
(``--policy scripted``): the monitor's alarm hands the episode to the corrector, and the
episode's metrics say when the failure came, when it was seen and whether it was undone."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from recovlm.cli import app
from recovlm.policies.base import Decision
from recovlm.policies.factory import make_policy
from recovlm.policies.monitored import OscillationMonitor, direction
from recovlm.policies.scripted import opposites
from recovlm.tasks import make_task

runner = CliRunner()


def test_the_scripted_policy_fails_as_its_seed_says_and_moves_against_the_reference():
    task = make_task("target-reach", key_visual_elements=True)
    try:
        a, b = make_policy("scripted", failure="drift", fail_rate=1.0), make_policy("reference")
        obs = task.reset(11)
        a.reset(task, 11)
        b.reset(task, 11)
        again = make_policy("scripted", failure="drift", fail_rate=1.0)
        again.reset(task, 11)
        assert (a.fail_at, a.mode) == (again.fail_at, again.mode) and 1 <= a.fail_at <= 4
        opposite = opposites(task)
        assert opposite["forward"] == "backward" and opposite["up"] == "down"
        for _ in range(a.fail_at - 1):  # the reference's own moves until the failure step
            d, r = a.act(obs), b.act(obs)
            assert d.action == r.action
            task.step(d.action)
            obs = task.observe()
        d, r = a.act(obs), b.act(obs)
        wanted = r.action if r.action != "stop" else a.last_move  # (a failure never stops)
        assert d.info["injected"] == "drift" and d.action == opposite[wanted]
    finally:
        task.close()


def test_the_oscillation_detector_sees_reversals_and_holds_not_steady_moves():
    class T:
        effects = make_task("target-reach").effects

    def run(actions):
        m = OscillationMonitor()
        alarms = []
        for a in actions:
            d = Decision(action=a) if a else Decision(actions=())
            v = direction(T, d)
            alarms.append(m.watch(T, None, v, held=not v.any())[0])
        return alarms

    assert not any(run(["forward"] * 6))
    assert run(["forward", "backward", "forward", "backward"])[-1]  # 2 reversals in 4 steps
    assert run(["forward", None, None]) == [False, False, True]  # no progress


def _run(tmp_path, monitor: str, *extra: str) -> list[dict]:
    out = tmp_path / monitor
    res = runner.invoke(app, ["run", "target-reach", "--policy", "scripted", "--monitor", monitor,
                              "--episodes", "6", "--seed", "5", "--no-frames", "--out", str(out),
                              *extra])
    assert res.exit_code == 0, res.output
    return [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]


def test_a_vlm_monitor_catches_the_injected_failures_and_the_corrector_recovers(tmp_path):
    eps = _run(tmp_path, "vlm", "--vlm", "literal:")
    failed = [e for e in eps if e["metrics"]["failure_injected"]]
    clean = [e for e in eps if not e["metrics"]["failure_injected"]]
    assert failed and clean  # seed 5: both kinds of episode
    assert all(e["metrics"]["detection"] == 1.0 for e in failed)
    assert all(e["metrics"]["detection_delay_steps"] <= 2 for e in failed)
    assert not any(e["metrics"]["false_alarm"] for e in eps)
    assert sum(e["metrics"]["recovered"] for e in failed) >= len(failed) / 2
    for e in failed:  # the base acted until the alarm, the corrector after it
        control = [s["decision"]["info"]["monitor"]["in_control"] for s in e["steps"]]
        first = control.index("corrector")
        assert set(control[:first]) <= {"base"} and set(control[first:]) == {"corrector"}
    assert all(e["metrics"]["model_calls"] == sum(len(s["queries"]) for s in e["steps"])
               for e in eps)
    summary = json.loads((tmp_path / "vlm" / "summary.json").read_text())
    assert summary["metrics"]["detection"]["n"] == len(failed)  # of the failed episodes only
    assert summary["metrics"]["false_alarm"]["count"] == 0


def test_without_a_monitor_the_failures_stay(tmp_path):
    eps = _run(tmp_path, "none")
    assert any(e["metrics"]["failure_injected"] for e in eps)
    assert not any(e["metrics"]["false_alarm"] or e["metrics"]["detection"] for e in eps)
    assert all(e["metrics"]["model_calls"] == 0 for e in eps)


@pytest.mark.parametrize("args,match", [
    (["--monitor", "vlm"], "--monitor vlm needs a model"),
    (["--monitor", "sometimes"], "--monitor must be one of vlm, oscillation, none"),
])
def test_bad_monitor_options_are_one_line(tmp_path, args, match):
    res = runner.invoke(app, ["run", "target-reach", "--policy", "scripted", *args,
                              "--out", str(tmp_path)])
    assert res.exit_code != 0 and match in res.output and "Traceback" not in res.output


def test_a_sweep_runs_watched_cells_and_tables_them(tmp_path):
    """A group's ``options: {monitor: ...}``: the cells take the group's models and strategies
    (the corrector's), Table I names the watch, and a monitors table has its rates."""
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text("name: mon\nepisodes: 3\nseed: 5\nsave_frames: false\ngroups:\n"
                   "  - tasks: [target-reach]\n    policies: [scripted]\n"
                   "    options: {monitor: oscillation}\n"
                   "  - tasks: [target-reach]\n    policies: [scripted]\n"
                   "    models: ['literal:']\n    strategies: [full]\n    options: {monitor: vlm}\n")
    res = runner.invoke(app, ["bench", str(cfg), "--out", str(tmp_path / "o"), "-q",
                              "--workers", "1"])
    assert res.exit_code == 0, res.output
    t1 = (tmp_path / "o" / "table_I.md").read_text()
    assert "| scripted watched by oscillation |" in t1
    assert "| scripted watched by vlm (corrector: full, literal answerer) |" in t1
    rows = [r for r in (tmp_path / "o" / "table_monitors.md").read_text().splitlines()
            if r.startswith("| target-reach__scripted+monitor=")]
    assert len(rows) == 2 and "| oscillation | reference |" in rows[0]
    assert "| vlm | full literal: |" in rows[1]
    cell = tmp_path / "o" / "target-reach__scripted+monitor=vlm__full__literal"
    rec = json.loads((cell / "episodes.jsonl").read_text().splitlines()[0])
    assert rec["monitor"] == "vlm" and "false_alarm" in rec["metrics"]
