"""A VLA over openpi's protocol (``--policy openpi``) against a stand-in server that speaks it
(msgpack-numpy over WebSocket, openpi-client's own format), run here on 127.0.0.1."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from recovlm.cli import app
from recovlm.eval.runner import run_episode
from recovlm.policies.factory import make_policy
from recovlm.policies.openpi_client import OpenPIClient, OpenPIError
from recovlm.tasks import make_task
from tests.policies.openpi_server import OpenPIServer


@pytest.fixture
def openpi_server():
    server = OpenPIServer()
    yield server
    server.close()


def test_the_observation_is_openpis_libero_layout_and_the_chunk_moves_the_arm(openpi_server):
    policy = make_policy("openpi", openpi_url=openpi_server.url, task="grasp-3d")
    task = make_task("grasp-3d", key_visual_elements=policy.visual_elements)
    try:
        obs = task.reset(1)
        policy.reset(task, 1)
        decisions = [policy.act(obs) for _ in range(6)]
    finally:
        task.close()
    # one request for the first five rows (openpi's LIBERO client replans every 5), then one more
    assert len(openpi_server.observations) == 2
    sent = openpi_server.observations[0]
    assert set(sent) == {"observation/image", "observation/wrist_image", "observation/state",
                         "prompt"}
    for key in ("observation/image", "observation/wrist_image"):
        assert sent[key].shape == (224, 224, 3) and sent[key].dtype == np.uint8
        assert sent[key].std() > 5  # a picture, not padding
    assert sent["observation/state"].dtype == np.float32 and sent["observation/state"].shape == (8,)
    assert np.allclose(sent["observation/state"][:3], task.world.ee_pos(), atol=1e-5)
    assert sent["prompt"] == "move the gripper to the water bottle"  # OpenVLA's words
    # +1 cm along x is forward: the task's move, within its step size
    assert decisions[0].move_m == pytest.approx((0.01, 0.0, 0.0))
    q = decisions[0].queries[0]
    assert q["name"] == "openpi" and len(q["chunk"]) == 10 and q["executed_rows"] == 5
    assert q["request_bytes"] > 224 * 224 * 3
    assert not decisions[1].queries and decisions[5].queries  # asked again at the sixth step
    json.dumps([d.queries for d in decisions])


SIX_TASKS = ("lego-assembly", "rotation", "target-reach", "grasp-1d", "grasp-2d", "grasp-3d")


@pytest.mark.parametrize("task_id", SIX_TASKS)
def test_a_vla_served_by_the_stand_in_runs_every_motion_task(openpi_server, task_id):
    policy = make_policy("openpi", openpi_url=openpi_server.url, task=task_id)
    task = make_task(task_id, key_visual_elements=policy.visual_elements)
    try:
        rec = run_episode(task, policy, seed=3)
    finally:
        task.close()
    assert rec["n_steps"] == task.protocol.max_steps  # a VLA never says stop
    assert len(openpi_server.observations) == -(-rec["n_steps"] // 5)
    assert rec["policy_error"] is None


def test_the_cli_runs_openpi_and_records_every_request(openpi_server, tmp_path):
    res = CliRunner().invoke(app, ["run", "target-reach", "--policy", "openpi", "--openpi-url",
                                   openpi_server.url, "--episodes", "1", "--no-frames",
                                   "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    ep = json.loads((tmp_path / "episodes.jsonl").read_text().splitlines()[0])
    assert ep["n_steps"] == 20 and len(openpi_server.observations) == 4
    assert sum(len(s["queries"]) for s in ep["steps"]) == 4
    forward = [s["achieved"][0] for s in ep["steps"] if s["achieved"]]
    assert forward and all(x >= -1e-4 for x in forward)  # every move forward or blocked


@pytest.mark.parametrize("behaviour,match", [
    ("text", "failed instead of sending an action chunk: ValueError: bad image"),
    ("close", "closed the connection"),
    ("no_actions", "without an action chunk"),
    ("nan", "NaN or inf"),
    ("sleep", "did not answer within 0.5 s"),
])
def test_bad_replies_are_clear_errors(openpi_server, behaviour, match):
    openpi_server.behaviour = behaviour
    client = OpenPIClient(openpi_server.url, timeout=0.5)
    with pytest.raises(OpenPIError, match=match):
        client.infer({"prompt": "x", "observation/state": np.zeros(8, np.float32)})
    client.close()


def test_no_server_and_a_bad_url_are_one_line(tmp_path):
    with pytest.raises(ValueError, match="ws:// or wss://"):
        OpenPIClient("http://127.0.0.1:1")
    with pytest.raises(OpenPIError, match="cannot connect to the openpi server at ws://127.0.0.1:9"):
        OpenPIClient("ws://127.0.0.1:9", connect_timeout=2).infer({"prompt": "x"})


def test_an_outage_is_not_recorded_and_the_run_resumes(openpi_server, tmp_path):
    """A server that drops the connection stops the run without recording the episode in
    flight (it is not a result); --resume then runs it."""
    openpi_server.behaviour = "close"
    args = ["run", "target-reach", "--policy", "openpi", "--openpi-url", openpi_server.url,
            "--episodes", "1", "--no-frames", "--out", str(tmp_path)]
    res = CliRunner().invoke(app, args)
    assert res.exit_code != 0 and "closed the connection" in res.output
    assert not (tmp_path / "episodes.jsonl").exists() or \
        not (tmp_path / "episodes.jsonl").read_text().strip()
    openpi_server.behaviour = "ok"
    res = CliRunner().invoke(app, args + ["--resume"])
    assert res.exit_code == 0, res.output
    assert len((tmp_path / "episodes.jsonl").read_text().splitlines()) == 1


def test_bench_runs_openpi_cells_on_the_server_given(openpi_server, tmp_path):
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text("name: pi\nepisodes: 1\nsave_frames: false\ngroups:\n"
                   "  - tasks: [grasp-1d]\n    policies: [openpi]\n")
    dry = CliRunner().invoke(app, ["bench", str(cfg), "--out", str(tmp_path / "o"), "--dry-run"])
    assert dry.exit_code == 0, dry.output
    res = CliRunner().invoke(app, ["bench", str(cfg), "--out", str(tmp_path / "o"), "-q",
                                   "--openpi-url", openpi_server.url, "--workers", "1"])
    assert res.exit_code == 0, res.output
    cell = tmp_path / "o" / "grasp-1d__openpi__-__-"
    ep = json.loads((cell / "episodes.jsonl").read_text().splitlines()[0])
    assert ep["policy"] == "openpi" and ep["n_steps"] == 15
    assert len(openpi_server.observations) == 3


def test_a_vla_over_openpi_watched_by_the_oscillation_detector(openpi_server):
    """The stand-in's chunk moves forward only: the detector sees no reversal and no hold,
    so the VLA keeps control (and its requests are the episode's model calls)."""
    policy = make_policy("openpi", openpi_url=openpi_server.url, task="target-reach",
                         monitor="oscillation")
    task = make_task("target-reach", key_visual_elements=policy.visual_elements)
    try:
        rec = run_episode(task, policy, seed=3)
    finally:
        task.close()
    assert rec["metrics"]["false_alarm"] == 0.0 and rec["metrics"]["failure_injected"] == 0.0
    assert {s["decision"]["info"]["monitor"]["in_control"] for s in rec["steps"]} == {"base"}
    assert rec["metrics"]["model_calls"] == len(openpi_server.observations) == 4
