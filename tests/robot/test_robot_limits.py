"""The robot's safety limits are facts (issue 26, point 4 and 5): finite positive limits only,
the spec's workspace enforced on every move with its cut event, nothing moves after a stop
until an explicit resume, request bodies capped whatever Content-Length says, and a total
deadline on each of the client's requests. Real HTTP on 127.0.0.1, the simulator behind."""

from __future__ import annotations

import math
import socket
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np
import pytest
from pydantic import ValidationError
from typer.testing import CliRunner

from recovlm.cli import app
from recovlm.robot.base import Move, RobotConnectionError, RobotError
from recovlm.robot.client import RobotClient, RobotEpisode
from recovlm.robot.server import MAX_BODY, Limits, RobotServer
from recovlm.robot.sim import SimRobot
from recovlm.spec import spec_of
from recovlm.tasks.registry import get_task_class, make_task

TASK = "target-reach"


@pytest.fixture
def server():
    srv = RobotServer(SimRobot(make_task(TASK)), image_format="png").start()
    yield srv
    srv.close()


@pytest.mark.parametrize("field,value", [("max_translation_m", math.nan),
                                         ("max_translation_m", math.inf),
                                         ("max_translation_m", 0.0),
                                         ("max_yaw_deg", math.nan),
                                         ("max_yaw_deg", -5.0)])
def test_limits_must_be_finite_and_positive(field, value):
    with pytest.raises(ValidationError):
        Limits(**{field: value})


def test_a_workspace_box_must_be_finite_and_ordered():
    with pytest.raises(ValidationError, match="finite"):
        Limits(workspace=((0.0, 0.0, 0.0), (math.nan, 1.0, 1.0)))
    with pytest.raises(ValidationError, match="min below its max"):
        Limits(workspace=((0.5, 0.0, 0.0), (0.4, 1.0, 1.0)))


@pytest.mark.parametrize("args", [["--max-translation-m", "nan"], ["--max-yaw-deg", "nan"],
                                  ["--max-translation-m", "inf"],
                                  ["--workspace", "0,0,0,nan,1,1"]])
def test_robot_server_refuses_nan_limits_in_one_line(args):
    result = CliRunner().invoke(app, ["robot-server", "--sim", TASK, "--port", "0", *args])
    assert result.exit_code != 0
    assert "Traceback" not in result.output
    errors = [ln for ln in result.output.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and ("finite" in errors[0]), result.output


def test_after_stop_nothing_moves_until_resume(server):
    client = RobotClient(server.url)
    robot = server.robot
    try:
        ep = client.start_episode(2, None)
        client.step(ep.episode_id, 0, Move(kind="move", translation_m=(0.02, 0, 0)))
        client.stop()
        pose = robot.tool_pose()
        yaw0 = robot.task.world.ee_yaw()
        for call in (lambda: client.home(),
                     lambda: client.start_episode(3, None),
                     lambda: client.step(ep.episode_id, 1, Move(kind="move", yaw_deg=5.0))):
            with pytest.raises(RobotError, match="409: the robot was stopped .*POST /resume"):
                call()
        assert robot.tool_pose().xyz == pytest.approx(pose.xyz, abs=1e-6)
        assert robot.task.world.ee_yaw() == pytest.approx(yaw0, abs=1e-9)
        client.resume()
        with pytest.raises(RobotError, match="the episode is over"):  # the stop ended it
            client.step(ep.episode_id, 1, Move(kind="hold"))
        again = client.start_episode(3, None)
        client.step(again.episode_id, 0, Move(kind="move", translation_m=(0.01, 0, 0)))
        client.home()
    finally:
        client.close()


def _raw(port: int, request: bytes, read_for: float = 5.0) -> bytes:
    with socket.create_connection(("127.0.0.1", port), timeout=read_for) as s:
        s.sendall(request)
        chunks = []
        try:
            while True:
                data = s.recv(65536)
                if not data:
                    break
                chunks.append(data)
                if b"\r\n\r\n" in b"".join(chunks) and b"}" in chunks[-1]:
                    break
        except socket.timeout:
            pass
    return b"".join(chunks)


@pytest.mark.parametrize("length,status", [("-1", b"400"), ("+5", b"400"), ("1e3", b"400"),
                                           (str(MAX_BODY + 1), b"413")])
def test_a_body_is_never_read_past_the_cap(server, length, status):
    """A Content-Length of -1 used to read to the end of the stream; now it is refused at once
    while the client still holds the connection open with more to send."""
    head = (f"POST /step HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
            f"Content-Length: {length}\r\n\r\n").encode()
    t0 = time.monotonic()
    answer = _raw(server.port, head + b"x" * 1000)
    assert answer.startswith(b"HTTP/1.1 " + status), answer[:200]
    assert time.monotonic() - t0 < 4.0  # answered, not waiting for EOF


def test_a_chunked_body_is_refused(server):
    head = (b"POST /step HTTP/1.1\r\nHost: x\r\nTransfer-Encoding: chunked\r\n\r\n"
            b"5\r\nhello\r\n0\r\n\r\n")
    assert _raw(server.port, head).startswith(b"HTTP/1.1 411")


class _Trickle(BaseHTTPRequestHandler):
    """A hostile robot server: a valid status and headers, then a byte every 50 ms."""

    protocol_version = "HTTP/1.1"

    def log_message(self, *args):
        pass

    def do_GET(self):
        body = b'{"x": "' + b"a" * 400 + b'"}'
        self.send_response(200)
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        try:
            for b in body:
                self.wfile.write(bytes([b]))
                self.wfile.flush()
                time.sleep(0.05)
        except (BrokenPipeError, ConnectionResetError):
            pass


def test_the_client_has_a_total_deadline_per_request():
    httpd = ThreadingHTTPServer(("127.0.0.1", 0), _Trickle)
    httpd.daemon_threads = True
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    try:
        client = RobotClient(f"http://127.0.0.1:{httpd.server_address[1]}", timeout=0.5,
                             retry_pauses=(0.05,))
        t0 = time.monotonic()
        with pytest.raises(RobotConnectionError, match="timed out"):
            client.pose()
        assert time.monotonic() - t0 < 5.0  # two tries of 0.5 s, not 20 s of trickle each
        client.close()
    finally:
        httpd.shutdown()
        httpd.server_close()
    with pytest.raises(RobotError, match="finite number of seconds"):
        RobotClient("http://127.0.0.1:1", timeout=math.inf)


def test_the_spec_workspace_is_enforced_on_every_move(server):
    """The spec's box is tighter than the server's: the tool never leaves it, and the move
    that would cross it is cut with the simulator's event."""
    spec = spec_of(get_task_class(TASK))
    here = None
    env = RobotEpisode(spec, RobotClient(server.url))
    try:
        env.reset(0)
        here = np.asarray(env.client.pose().xyz, float)
        box = (tuple(here - 0.05), tuple(here + np.array([0.03, 0.05, 0.05])))
        env.task_spec = env.task_spec.model_copy(update={"workspace": box})
        forward = next(a for a, e in spec.effects.items() if e.translation[0] > 0)
        events = []
        for _ in range(3):
            events += env.step(forward).events
        x = env.client.pose().xyz[0]
        assert x <= box[1][0] + 2e-3, (x, box)
        assert "move cut at the workspace limit" in events
    finally:
        env.close()


class _Hostile(BaseHTTPRequestHandler):
    """A robot server whose answers are JSON but not the protocol's."""

    protocol_version = "HTTP/1.1"
    answers: dict = {}

    def log_message(self, *args):
        pass

    def _answer(self):
        import json

        body = json.dumps(self.answers.get(self.path.split("?")[0], {})).encode()
        self.send_response(200)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    do_GET = do_POST = _answer


@pytest.mark.parametrize("path,answer,call,match", [
    ("/info", {"cameras": 7}, lambda c: c.info(), "not a RobotInfo"),
    ("/pose", {"xyz": "here"}, lambda c: c.pose(), "not a Pose"),
    ("/observe", {"images": ["x"]}, lambda c: c.observe("e"), "has no images"),
    ("/observe", {"images": {"top": {"format": "png", "data": 5}}}, lambda c: c.observe("e"),
     "does not decode"),
    ("/episodes", [], lambda c: c.start_episode(0), "not a EpisodeInfo"),
    ("/step", {"index": "two"},
     lambda c: c.step("e", 0, Move(kind="hold")), "not a StepResult"),
])
def test_a_hostile_robot_servers_answers_are_one_line_errors(path, answer, call, match):
    handler = type("H", (_Hostile,), {"answers": {path: answer}})
    httpd = ThreadingHTTPServer(("127.0.0.1", 0), handler)
    httpd.daemon_threads = True
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    client = RobotClient(f"http://127.0.0.1:{httpd.server_address[1]}", retry_pauses=())
    try:
        with pytest.raises(RobotError, match=match):
            call(client)
    finally:
        client.close()
        httpd.shutdown()
        httpd.server_close()


def test_the_clients_answers_are_capped_before_decoding(monkeypatch):
    import recovlm.robot.client as client_module

    class Big(_Hostile):
        answers = {"/pose": {"xyz": [0, 0, 0], "pad": "x" * 5000}}

    monkeypatch.setattr(client_module, "MAX_ANSWER_BYTES", 1000)
    httpd = ThreadingHTTPServer(("127.0.0.1", 0), Big)
    httpd.daemon_threads = True
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    client = RobotClient(f"http://127.0.0.1:{httpd.server_address[1]}", retry_pauses=())
    try:
        with pytest.raises(RobotConnectionError, match="over recovlm's 1000 byte cap"):
            client.pose()
    finally:
        client.close()
        httpd.shutdown()
        httpd.server_close()
