"""OpenVLA policy against the fake deploy.py server (POST /act), on target-reach."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from recovlm.cli import app
from recovlm.policies.factory import make_policy
from recovlm.tasks import make_task
from tests.conftest_servers import json_numpy_decode


def test_openvla_step_maps_the_7_vector(openvla_server):
    policy = make_policy("openvla", openvla_url=openvla_server.url, unnorm_key="bridge_orig",
                         task="target-reach")
    task = make_task("target-reach", key_visual_elements=policy.visual_elements)
    try:
        obs = task.reset(2)
        policy.reset(task, 2)
        d = policy.act(obs)
    finally:
        task.close()
    # default reply [0.01, -0.02, 0.03, 0, 0, 0.1, 1]: z cannot move in target-reach
    assert d.move_m == pytest.approx((0.01, -0.02, 0.0))
    body = json_numpy_decode(openvla_server.bodies[0])
    assert body["instruction"] == "move the blue cube to the green box"
    assert body["unnorm_key"] == "bridge_orig"
    assert np.array_equal(body["image"], obs.images["top"])
    q = d.queries[0]
    assert q["raw_action"][6] == 1.0 and q["request_bytes"] > 0
    json.dumps(d.queries)


def test_openvla_clips_to_step_and_handles_rotation(openvla_server):
    from recovlm.policies.openvla_policy import OpenVLAPolicy
    from tests.prompting.stubs import RotationStub

    policy = OpenVLAPolicy(client=None, scale=10.0)
    task = make_task("target-reach", key_visual_elements=("goal_area",))
    try:
        obs = task.reset(0)
        policy.reset(task, 0)
        mapped = policy.map_action(np.array([0.01, -0.5, 0.2, 0, 0, 0, 0]), obs)
        assert mapped["move_m"] == pytest.approx((0.04, -0.04, 0.0))
    finally:
        task.close()
    rot = RotationStub.make(elements=False)
    policy.reset(rot, 0)
    assert policy.map_action(np.array([0, 0, 0, 0, 0, np.deg2rad(0.3), 0]), rot.obs()) == \
        {"yaw_deg": pytest.approx(3.0)}
    assert policy.map_action(np.array([0, 0, 0, 0, 0, 1.0, 0]), rot.obs()) == {"yaw_deg": 5.0}


def test_cli_openvla_run(openvla_server, tmp_path):
    res = CliRunner().invoke(app, ["run", "target-reach", "--policy", "openvla", "--openvla-url",
                                   openvla_server.url, "--unnorm-key", "bridge_orig",
                                   "--episodes", "1", "--no-frames", "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    ep = json.loads((tmp_path / "episodes.jsonl").read_text().splitlines()[0])
    assert ep["n_steps"] == 20 and len(openvla_server.requests) == 20
    assert all(s["action"] == "move" for s in ep["steps"])
    assert ep["visual_elements"] == ["goal_area"]
