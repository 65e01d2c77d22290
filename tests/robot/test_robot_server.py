"""The robot server over real HTTP on 127.0.0.1, with the simulator behind it.

Pinned: a run through ``robot-server --sim`` logs the same episodes as the in-process run of
the same seeds (reference policy; a VLM policy against a stand-in OpenAI-compatible server);
a retried step never moves twice; the server enforces its workspace box, largest move and
stop; a dropped server ends the run with a clear error and ``--resume`` finishes it with the
same episodes; a task defined only in YAML runs through the server.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
import yaml

from recovlm.eval.motion_kind import run_episodes
from recovlm.policies.factory import make_policy
from recovlm.robot.base import Move, RobotConnectionError, RobotError
from recovlm.robot.client import RobotClient, RobotEpisode
from recovlm.robot.server import Limits, RobotServer
from recovlm.robot.sim import SimRobot
from recovlm.spec import dump_spec, load_spec, spec_of
from recovlm.tasks.registry import get_task_class, make_task
from tests.conftest_servers import chat_reply

TASK = "target-reach-wide"  # a physical goal on the table, as a real setup has
META = {"task": TASK, "policy": "reference", "strategy": None, "model": None}


@pytest.fixture
def sim_server():
    servers = []

    def start(task_id: str = TASK, **kw) -> RobotServer:
        server = RobotServer(SimRobot(make_task(task_id)), image_format="png", **kw).start()
        servers.append(server)
        return server

    yield start
    for s in servers:
        s.close()


def _episodes(path: Path) -> list[dict]:
    out = []
    for line in path.read_text().splitlines():
        ep = json.loads(line)
        ep.pop("wall_s")
        ep["scenario"].pop("robot", None)
        out.append(ep)
    return out


def _in_process(task_id, policy, n, out, meta, **policy_kw):
    env = make_task(task_id, key_visual_elements=getattr(policy, "visual_elements", True))
    try:
        run_episodes(env, policy, n, 0, out, meta, save_frames=False)
    finally:
        env.close()
    return _episodes(out / "episodes.jsonl")


def _remote(url, spec, policy, n, out, meta, resume=False):
    env = RobotEpisode(spec, RobotClient(url, retry_pauses=(0.05, 0.1)),
                       key_visual_elements=getattr(policy, "visual_elements", True))
    try:
        run_episodes(env, policy, n, 0, out, meta, save_frames=False, resume=resume)
    finally:
        env.close()
    return _episodes(out / "episodes.jsonl")


def test_reference_through_the_server_equals_in_process(sim_server, tmp_path):
    local = _in_process(TASK, make_policy("reference"), 3, tmp_path / "local", META)
    server = sim_server()
    remote = _remote(server.url, spec_of(get_task_class(TASK)), make_policy("reference"), 3,
                     tmp_path / "remote", META)
    assert remote == local
    assert all(ep["metrics"]["coverage"] > 0.9 for ep in remote)  # and they did the task


def _stand_in(req):
    """A stand-in model: a structured answer picks a choice by a hash of the images it was
    sent, so its answers differ by image and agree only when the pixels agree."""
    body = req.json
    digest = hashlib.sha256(json.dumps(
        [p for m in body["messages"] if isinstance(m["content"], list)
         for p in m["content"] if p.get("type") == "image_url"]).encode()).digest()
    fmt = body.get("response_format")
    if not fmt:
        return chat_reply("The cube is to the left of and below the red square.")
    schema = fmt["json_schema"]["schema"]
    answer = {}
    for i, (name, prop) in enumerate(schema["properties"].items()):
        choices = prop.get("enum") or schema.get("$defs", {}).get(
            prop.get("$ref", "").split("/")[-1], {}).get("enum")
        answer[name] = choices[digest[i] % len(choices)] if choices else "seen"
    return chat_reply(json.dumps(answer))


def test_vlm_policy_through_the_server_equals_in_process(sim_server, openai_server, tmp_path):
    openai_server.default = _stand_in
    meta = {**META, "policy": "vlm", "strategy": "full", "model": "openai:stand-in"}

    def policy(task):
        return make_policy("vlm", strategy="full", vlm="openai:stand-in",
                           base_url=openai_server.url + "/v1", task=task)

    local = _in_process(TASK, policy(TASK), 2, tmp_path / "local", meta)
    sent_local = len(openai_server.requests)
    server = sim_server()
    spec = spec_of(get_task_class(TASK))
    remote = _remote(server.url, spec, policy(spec), 2, tmp_path / "remote", meta)
    assert len(openai_server.requests) == 2 * sent_local
    strip = lambda eps: [{**ep, "steps": [{**s, "queries": [
        {k: v for k, v in q.items() if k not in ("latency_s", "wall_s")} for q in s["queries"]]}
        for s in ep["steps"]]} for ep in eps]
    assert strip(remote) == strip(local)
    actions = {s["action"] for ep in remote for s in ep["steps"]}
    assert len(actions) > 1  # the answers moved the cube, not one constant reply


def test_a_retried_step_never_moves_twice(sim_server):
    server = sim_server()
    client = RobotClient(server.url)
    try:
        ep = client.start_episode(3, ["goal_area", "target_marker"])
        before = client.pose().xyz
        move = Move(kind="move", translation_m=(0.03, 0.0, 0.0), label="forward")
        first = client.step(ep.episode_id, 0, move, step_id="a" * 16)
        again = client.step(ep.episode_id, 0, move, step_id="a" * 16)
        after = client.pose().xyz
        assert again.replayed and not first.replayed
        assert again.achieved == first.achieved
        assert after[0] - before[0] == pytest.approx(0.03, abs=2e-3)  # moved once, not twice
        with pytest.raises(RobotError, match="409: step 0 out of order"):
            client.step(ep.episode_id, 0, move, step_id="b" * 16)  # a new id for a done step
        with pytest.raises(RobotError, match="out of order: this episode's next step is 1"):
            client.step(ep.episode_id, 2, move, step_id="c" * 16)  # a lost step is not skipped
        with pytest.raises(RobotError, match="is not the current one"):
            client.step("old-episode", 1, move, step_id="d" * 16)
    finally:
        client.close()


def test_a_retry_after_a_lost_answer_gets_the_record(sim_server):
    """The client times out while the step runs; its retry (same id) waits for the step and
    gets its result: one move."""
    server = sim_server()
    robot = server.robot
    slow = robot.apply

    def apply_slowly(move):
        import time
        time.sleep(2.0)  # well past the client's timeout, however loaded the machine
        return slow(move)

    robot.apply = apply_slowly
    client = RobotClient(server.url, timeout=1.0, retry_pauses=(0.2, 0.5, 1.0, 2.0, 4.0, 8.0))
    try:
        ep = client.start_episode(3, None)
        x0 = robot.tool_pose().xyz[0]
        res = client.step(ep.episode_id, 0, Move(kind="move", translation_m=(0.03, 0, 0)))
        assert res.replayed
        assert robot.tool_pose().xyz[0] - x0 == pytest.approx(0.03, abs=2e-3)
    finally:
        client.close()


def test_the_server_enforces_its_limits_and_stop(sim_server):
    server = sim_server(limits=Limits(workspace=((0.30, -0.32, 0.0), (0.78, 0.32, 1.0)),
                                      max_translation_m=0.05, max_yaw_deg=10))
    client = RobotClient(server.url)
    try:
        ep = client.start_episode(1, None)
        with pytest.raises(RobotError, match="400: move of 0.0600 m exceeds this robot's "
                                             "largest move, 0.05 m"):
            client.step(ep.episode_id, 0, Move(kind="move", translation_m=(0.06, 0, 0)))
        with pytest.raises(RobotError, match="turn of 12.00 deg exceeds"):
            client.step(ep.episode_id, 0, Move(kind="move", yaw_deg=12))
        # walk to the box's +x face: the move that would cross it is cut there, and says so
        events, i = [], 0
        while not events and i < 20:
            res = client.step(ep.episode_id, i, Move(kind="move", translation_m=(0.05, 0, 0)))
            events, i = res.events, i + 1
        assert events == ["move cut at the workspace limit"]
        assert res.limited[0] < 0.05 and res.commanded[0] == 0.05
        assert client.pose().xyz[0] <= 0.78 + 2e-3
        client.stop()
        with pytest.raises(RobotError, match="stopped \\(POST /stop\\)"):
            client.step(ep.episode_id, i, Move(kind="move", translation_m=(-0.01, 0, 0)))
        client.resume()  # the operator releases the stop; then a new episode may move
        again = client.start_episode(1, None)
        client.step(again.episode_id, 0, Move(kind="hold"))
    finally:
        client.close()


def test_bad_requests_get_specific_errors(sim_server):
    server = sim_server()
    with httpx.Client(base_url=server.url) as http:
        r = http.post("/step", json={"episode_id": "x", "step_id": "y" * 10, "index": 0,
                                     "move": {"kind": "jump"}})
        assert r.status_code == 422 and "move.kind" in r.json()["error"]
        r = http.post("/step", content=b"{not json")
        assert r.status_code == 400 and "not JSON" in r.json()["error"]
        r = http.post("/step", json={"episode_id": "x", "step_id": "y" * 10, "index": 0,
                                     "move": {"kind": "hold"}})
        assert r.status_code == 409 and "no episode started" in r.json()["error"]
        r = http.get("/nowhere")
        assert r.status_code == 404 and "POST /step" in r.json()["error"]
        r = http.post("/episodes", json={"seed": 1, "visual_elements": ["laser"]})
        assert r.status_code == 409 and "unknown visual elements" in r.json()["error"]
        r = http.post("/step", content=b'{"episode_id": "x", "step_id": "yyyyyyyyyy", '
                      b'"index": 0, "move": {"kind": "move", "translation_m": [1e400, 0, 0]}}')
        assert r.status_code == 422 and "must be finite" in r.json()["error"]


def _serve_in_subprocess(task_id: str = TASK) -> tuple[subprocess.Popen, str]:
    """``recovlm robot-server --sim TASK --port 0`` as its own process; its URL."""
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2] / "src")}
    proc = subprocess.Popen([sys.executable, "-m", "recovlm", "robot-server", "--sim", task_id,
                             "--port", "0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env)
    line = proc.stdout.readline()
    match = re.search(r"on (http://127\.0\.0\.1:\d+)", line)
    if not match:
        proc.kill()
        raise AssertionError(f"robot-server did not start: {line!r} {proc.stderr.read()}")
    return proc, match.group(1)


class _KillServerAt:
    """The reference policy, which kills the server process before its ``n``-th decision."""

    def __init__(self, proc: subprocess.Popen, n: int) -> None:
        self.inner, self.proc, self.n, self.calls = make_policy("reference"), proc, n, 0
        self.id, self.strategy = "reference", None

    def reset(self, task, seed):
        self.inner.reset(task, seed)

    def act(self, obs):
        self.calls += 1
        if self.calls == self.n:
            self.proc.kill()
            self.proc.wait(timeout=10)
        return self.inner.act(obs)


def test_a_killed_server_ends_the_run_and_resume_finishes_it(tmp_path):
    local = _in_process(TASK, make_policy("reference"), 3, tmp_path / "local", META)
    spec = spec_of(get_task_class(TASK))
    proc, url = _serve_in_subprocess()
    try:  # killed in the middle of episode 2
        with pytest.raises(RobotConnectionError, match="unreachable .* rerun with --resume"):
            _remote(url, spec, _KillServerAt(proc, len(local[0]["steps"]) + 3), 3,
                    tmp_path / "remote", META)
    finally:
        proc.kill()
        proc.wait(timeout=10)
    kept = _episodes(tmp_path / "remote" / "episodes.jsonl")
    assert kept == local[:1]  # the finished episode is kept, the one in flight is not
    proc, url = _serve_in_subprocess()
    try:
        remote = _remote(url, spec, make_policy("reference"), 3, tmp_path / "remote", META,
                         resume=True)
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    assert remote == local


def test_yaml_only_task_runs_through_the_server(sim_server, tmp_path):
    """A task the code does not define: its own id, words, step protocol and budget, on the
    target-reach scene, with the reference perception it names."""
    data = yaml.safe_load(dump_spec(spec_of(get_task_class(TASK))))
    data.update(id="cube-to-pad", title="Cube to pad", perception="target-reach-wide")
    data["protocol"].update(max_steps=8, step_size=0.05, shrink=0.95)
    data["facts"]["names"] = {"tool": "the blue cube", "target": "the green pad"}
    data["facts"]["names_with_elements"] = {"tool": "the blue cube",
                                            "target": "the red dot on the pad"}
    path = tmp_path / "cube-to-pad.yaml"
    path.write_text(yaml.safe_dump(data))
    spec = load_spec(path)
    server = sim_server()
    meta = {**META, "task": "cube-to-pad"}
    eps = _remote(server.url, spec, make_policy("reference"), 2, tmp_path / "yaml", meta)
    assert [ep["task"] for ep in eps] == ["cube-to-pad"] * 2
    assert all(ep["n_steps"] <= 8 for ep in eps)
    assert eps[0]["steps"][0]["step_size"] == 0.05
    assert all(ep["metrics"]["coverage"] > 0.5 for ep in eps)
    # and a VLM policy words its prompts from the YAML (literal answerer: reads the words)
    pol = make_policy("vlm", strategy="full", vlm="literal:", task=spec)
    eps = _remote(server.url, spec, pol, 1, tmp_path / "yaml-vlm",
                  {**meta, "policy": "vlm", "strategy": "full", "model": "literal:"})
    texts = " ".join(p.get("text", "") if isinstance(p, dict) else str(p)
                     for q in eps[0]["steps"][0]["queries"] for m in q["messages"]
                     for p in m["parts"])
    assert "the red dot on the pad" in texts and "the red square" not in texts
    assert eps[0]["metrics"]["coverage"] > 0.5  # the literal reading of these words works


def test_a_task_needs_the_robot_to_have_its_cameras(sim_server):
    server = sim_server()
    spec = spec_of(get_task_class("lego-assembly"))  # top and side cameras
    with pytest.raises(RobotError, match="needs cameras \\['side'\\]"):
        RobotEpisode(spec, RobotClient(server.url))


def test_no_server_is_a_clear_error():
    client = RobotClient("http://127.0.0.1:9", retry_pauses=(0.01,))
    with pytest.raises(RobotConnectionError, match="unreachable"):
        client.info()
    with pytest.raises(RobotError, match="--robot"):
        RobotClient("ftp://robot")


def test_the_operator_is_asked_before_each_episode(sim_server, tmp_path):
    server = sim_server()
    env = RobotEpisode(spec_of(get_task_class(TASK)), RobotClient(server.url))
    asked = []
    env.before_episode = asked.append  # --confirm-episodes waits for Enter here
    try:
        run_episodes(env, make_policy("reference"), 2, 0, tmp_path, META, save_frames=False)
    finally:
        env.close()
    assert asked == [ep["seed"] for ep in _episodes(tmp_path / "episodes.jsonl")]


def test_openvla_through_the_server_equals_in_process(sim_server, openvla_server, tmp_path):
    """Any policy: the OpenVLA client's free moves go through the server as in process."""
    meta = {**META, "policy": "openvla", "model": "openvla"}

    def policy(task):
        return make_policy("openvla", openvla_url=openvla_server.url, task=task)

    local = _in_process(TASK, policy(TASK), 1, tmp_path / "local", meta)
    server = sim_server()
    spec = spec_of(get_task_class(TASK))
    remote = _remote(server.url, spec, policy(spec), 1, tmp_path / "remote", meta)
    # in process a free move logs its requested turn as achieved (MotionTask.move_continuous);
    # the robot reports the turn it measured: that one number may differ, nothing else
    strip = lambda eps: [{**ep, "steps": [{**s, "achieved": s["achieved"][:3], "queries": [
        {k: v for k, v in q.items() if k != "latency_s"} for q in s["queries"]]}
        for s in ep["steps"]]} for ep in eps]
    assert strip(remote) == strip(local)
    assert remote[0]["steps"][0]["action"] == "move"
    assert all(abs(s["achieved"][3]) < 1e-3 for s in remote[0]["steps"])
