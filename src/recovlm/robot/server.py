"""``recovlm robot-server``: a :class:`~recovlm.robot.base.Robot` over HTTP (JSON; images as
JPEG or PNG, base64 in the JSON).

Routes (bodies are the pydantic models of :mod:`recovlm.robot.base`):

=================== ==================================================================
``GET  /info``      :class:`RobotInfo`: cameras, limits, key visual elements
``POST /episodes``  :class:`EpisodeStart` -> :class:`EpisodeInfo` (home, or re-randomize)
``GET  /observe``   ``{"episode_id", "images": {camera: {"format", "data"}}}``
``GET  /pose``      :class:`Pose` of the tool
``POST /step``      :class:`StepRequest` -> :class:`StepResult`
``POST /stop``      halt now; nothing moves (no step, episode start or home) until a resume
``POST /resume``    release a stop (the operator has checked the arm): episodes may start
``POST /home``      go to the home pose (no episode needed; refused while stopped)
=================== ==================================================================

Why the server and not the client holds the safety rules: a client is whatever a user runs
(any policy, any bug); the server is next to the arm. It cuts every move at its workspace box
(the move is shortened to the boundary, and the step's events say so, as in the simulator),
refuses a move longer than ``max_translation_m`` or a turn past ``max_yaw_deg`` outright (a
400 naming the limit; the limits themselves must be finite and positive), and after
``POST /stop`` moves nothing at all, not a step, not a new episode's reset, not ``/home``,
until an explicit ``POST /resume``. A request body is read only up to :data:`MAX_BODY`
bytes, whatever its ``Content-Length`` says (a negative or missing one on a POST reads
nothing; a chunked body is refused).

Why step ids: a client that timed out cannot know whether its step ran. It sends the same
request again; the server answers a ``step_id`` it has seen from its record (``replayed``),
and refuses a new id for an index that already ran (409), so the arm never moves twice for
one decision. Requests are served one at a time (one arm), except ``/stop``, which never
waits for a move in progress. Every robot call but the stop runs on one worker thread, the
same one for the server's life: a robot's resources may be bound to the thread that made
them (an OpenGL context is), and one arm takes one command at a time anyway.
"""

from __future__ import annotations

import base64
import io
import json
import threading
import uuid
from concurrent.futures import ThreadPoolExecutor
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Annotated, Any, Literal

import numpy as np
from PIL import Image
from pydantic import BaseModel, Field, ValidationError, field_validator

from recovlm import numerics
from recovlm.robot.base import (EpisodeInfo, EpisodeStart, Move, Robot, RobotError, RobotInfo,
                                StepRequest, StepResult)

#: the largest request body the server reads (a step is a few hundred bytes)
MAX_BODY = 64 * 1024


class Limits(BaseModel):
    """The server's safety limits; ``None`` workspace means the robot's own (the simulated
    task's box), and a real robot must be given one."""

    workspace: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    max_translation_m: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 0.10
    max_yaw_deg: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 30.0

    @field_validator("workspace")
    @classmethod
    def _a_real_box(cls, box):
        if box is None:
            return box
        lo, hi = box
        if not all(np.isfinite([*lo, *hi])):
            raise ValueError("the workspace box must be finite")
        if any(a >= b for a, b in zip(lo, hi)):
            raise ValueError("the workspace box needs every min below its max")
        return box


def encode_image(image: np.ndarray, fmt: Literal["jpeg", "png"], quality: int = 95) -> str:
    buf = io.BytesIO()
    pil = Image.fromarray(np.ascontiguousarray(image, np.uint8))
    if fmt == "jpeg":
        pil.save(buf, "JPEG", quality=quality)
    else:
        pil.save(buf, "PNG", compress_level=1)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def limit_to_workspace(here: np.ndarray, delta: np.ndarray, box) -> tuple[np.ndarray, list[str]]:
    """Cut ``delta`` so the tool stays in ``box`` (a tool already outside may move back in,
    never farther out): the rule and arithmetic of the simulator's
    ``MotionTask._limit_to_workspace``, so a run through the server moves exactly as one in
    process."""
    if box is None:
        return delta, []
    lo, hi = (np.asarray(b, float) for b in box)
    target = np.clip(here + delta, np.minimum(lo, here), np.maximum(hi, here))
    if np.allclose(target - here, delta, atol=1e-9):
        return delta, []
    return target - here, ["move cut at the workspace limit"]


class _Episode:
    def __init__(self, episode_id: str) -> None:
        self.id = episode_id
        self.next_index = 0
        self.results: dict[str, StepResult] = {}
        self.done = False


class RobotServer:
    """Serves one robot on ``host:port`` (port 0 picks a free one) in a background thread;
    :meth:`serve_forever` for the CLI, :meth:`start`/:meth:`close` for tests."""

    def __init__(self, robot: Robot, host: str = "127.0.0.1", port: int = 0,
                 limits: Limits | None = None, image_format: Literal["jpeg", "png"] = "jpeg",
                 jpeg_quality: int = 95) -> None:
        self.robot = robot
        info = robot.info()
        self.limits = limits or Limits(workspace=info.workspace)
        if self.limits.workspace is None and not info.simulated:
            raise RobotError("a real robot needs a workspace box (--workspace "
                             "xmin,ymin,zmin,xmax,ymax,zmax, metres in the base frame)")
        self.image_format = image_format
        self.jpeg_quality = jpeg_quality
        self._lock = threading.Lock()  # one request at a time moves or reads the robot
        self._worker = ThreadPoolExecutor(1, thread_name_prefix="robot")
        self._stopped = threading.Event()
        self._episode: _Episode | None = None
        server = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"
            disable_nagle_algorithm = True

            def log_message(self, *args: Any) -> None:
                pass

            def do_GET(self) -> None:
                server._dispatch(self, "GET")

            def do_POST(self) -> None:
                server._dispatch(self, "POST")

        self._httpd = ThreadingHTTPServer((host, port), Handler)
        self._httpd.daemon_threads = True
        self.host, self.port = self._httpd.server_address[:2]
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> "RobotServer":
        self._thread = threading.Thread(target=self._httpd.serve_forever,
                                        kwargs={"poll_interval": 0.05}, daemon=True)
        self._thread.start()
        return self

    def serve_forever(self) -> None:
        try:
            self._httpd.serve_forever(poll_interval=0.2)
        finally:
            self._httpd.server_close()

    def close(self, close_robot: bool = True) -> None:
        """Stop serving (an in-flight request may still finish); then release the robot."""
        self._httpd.shutdown()
        self._httpd.server_close()
        if self._thread is not None:
            self._thread.join(timeout=10)
        if close_robot:
            with self._lock:
                self._call(self.robot.close)
        self._worker.shutdown(wait=True)

    def _call(self, fn, *args: Any) -> Any:
        """Run a robot call on the robot's own thread and wait for it."""
        return self._worker.submit(fn, *args).result()

    def __enter__(self) -> "RobotServer":
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # ------------------------------------------------------------------ routes
    def info(self) -> RobotInfo:
        info = self._call(self.robot.info)
        return info.model_copy(update={"workspace": self.limits.workspace,
                                       "max_translation_m": self.limits.max_translation_m,
                                       "max_yaw_deg": self.limits.max_yaw_deg,
                                       "image_format": self.image_format})

    def start_episode(self, req: EpisodeStart) -> EpisodeInfo:
        with self._lock:
            self._refuse_if_stopped("start an episode")
            info = self._call(self.robot.start_episode, req.seed, req.visual_elements,
                              req.finish)
            episode = _Episode(uuid.uuid4().hex)
            self._episode = episode
            return info.model_copy(update={"episode_id": episode.id})

    def observe(self, episode_id: str | None) -> dict[str, Any]:
        with self._lock:
            self._current(episode_id)
            images = self._call(self.robot.observe)
        return {"episode_id": episode_id, "images": {
            cam: {"format": self.image_format,
                  "data": encode_image(img, self.image_format, self.jpeg_quality)}
            for cam, img in images.items()}}

    def step(self, req: StepRequest) -> StepResult:
        with self._lock:
            ep = self._current(req.episode_id)
            seen = ep.results.get(req.step_id)
            if seen is not None:  # a retry of a step that ran: answer it, do not move again
                if seen.index != req.index:
                    raise _HTTPError(409, f"step id {req.step_id} was step {seen.index}, "
                                          f"not {req.index}")
                return seen.model_copy(update={"replayed": True})
            self._refuse_if_stopped("move")
            if ep.done:
                raise _HTTPError(409, "the episode is over; start a new one")
            if req.index != ep.next_index:
                raise _HTTPError(409, f"step {req.index} out of order: this episode's next "
                                      f"step is {ep.next_index}")
            move, events = self._limit(req.move)
            applied = self._call(self.robot.apply, move)
            result = StepResult(**applied.model_dump(), step_id=req.step_id, index=req.index,
                                commanded=req.move.translation_m, limited=move.translation_m)
            result.events[:0] = events
            ep.results[req.step_id] = result
            ep.next_index += 1
            ep.done = applied.done
            return result

    def stop(self) -> dict[str, Any]:
        """Never waits for the lock: a stop must reach the arm while a move runs."""
        self._stopped.set()
        self.robot.halt()
        return {"stopped": True}

    def resume(self) -> dict[str, Any]:
        """Release a stop: the operator says the arm may move again. The episode the stop
        interrupted stays over (its next step is refused); a new one may start."""
        with self._lock:
            was = self._stopped.is_set()
            self._stopped.clear()
            if was and self._episode is not None:
                self._episode.done = True
        return {"stopped": False}

    def home(self) -> dict[str, Any]:
        with self._lock:
            self._refuse_if_stopped("go home")
            self._call(self.robot.home)
            if self._episode is not None:
                self._episode.done = True  # the scene's start state is gone
        return {"homed": True}

    def pose(self) -> dict[str, Any]:
        with self._lock:
            return self._call(self.robot.tool_pose).model_dump()

    # ------------------------------------------------------------------ helpers
    def _refuse_if_stopped(self, what: str) -> None:
        if self._stopped.is_set():
            raise _HTTPError(409, f"the robot was stopped (POST /stop) and will not {what}: "
                                  "check the arm, then POST /resume to release it")

    def _current(self, episode_id: str | None) -> _Episode:
        ep = self._episode
        if ep is None:
            raise _HTTPError(409, "no episode started: POST /episodes first")
        if episode_id != ep.id:
            raise _HTTPError(409, f"episode {episode_id} is not the current one "
                                  "(the server restarted or another client started one)")
        return ep

    def _limit(self, move: Move) -> tuple[Move, list[str]]:
        if move.kind != "move":
            return move, []
        t = np.asarray(move.translation_m, float)
        lim = self.limits
        if numerics.norm(t) > lim.max_translation_m + 1e-12:
            raise _HTTPError(400, f"move of {numerics.norm(t):.4f} m exceeds this robot's "
                                  f"largest move, {lim.max_translation_m} m "
                                  "(--max-translation-m)")
        if abs(move.yaw_deg) > lim.max_yaw_deg + 1e-12:
            raise _HTTPError(400, f"turn of {move.yaw_deg:.2f} deg exceeds this robot's "
                                  f"largest turn, {lim.max_yaw_deg} deg (--max-yaw-deg)")
        here = np.asarray(self._call(self.robot.tool_pose).xyz, float)
        cut, events = limit_to_workspace(here, t, lim.workspace)
        if not events:
            return move, []
        return move.model_copy(update={"translation_m": tuple(float(v) for v in cut)}), events

    def _dispatch(self, h: BaseHTTPRequestHandler, method: str) -> None:
        path, _, query = h.path.partition("?")
        params = dict(p.split("=", 1) for p in query.split("&") if "=" in p)
        try:
            raw = self._read_body(h)
            body = self._route(method, path, params, raw)
            self._send(h, 200, body)
        except _HTTPError as err:
            self._send(h, err.status, {"error": err.message})
        except ValidationError as err:
            first = err.errors()[0]
            loc = ".".join(str(p) for p in first["loc"]) or "body"
            self._send(h, 422, {"error": f"{loc}: {first['msg']}"})
        except RobotError as err:
            self._send(h, 409, {"error": str(err)})
        except Exception as err:  # the robot failed: say so, keep serving
            self._send(h, 500, {"error": f"{type(err).__name__}: {err}"})

    @staticmethod
    def _read_body(h: BaseHTTPRequestHandler) -> bytes:
        """At most :data:`MAX_BODY` bytes, read only as far as a valid ``Content-Length``
        says (never "to the end of the stream")."""
        if "chunked" in (h.headers.get("Transfer-Encoding") or "").lower():
            h.close_connection = True
            raise _HTTPError(411, "chunked request bodies are not accepted: send "
                                  "Content-Length")
        text = (h.headers.get("Content-Length") or "0").strip()
        if not text.isdigit():  # also "-1", "+5", "1e3": a length is digits only
            h.close_connection = True
            raise _HTTPError(400, f"Content-Length {text[:40]!r} is not a length in bytes")
        length = int(text)
        if length > MAX_BODY:
            h.close_connection = True  # the unread body must not be taken for a request
            raise _HTTPError(413, f"request body over {MAX_BODY} bytes")
        return h.rfile.read(length) if length else b""

    def _route(self, method: str, path: str, params: dict[str, str], raw: bytes) -> Any:
        def body(model: type[BaseModel]) -> Any:
            try:
                data = json.loads(raw or b"{}")
            except ValueError:
                raise _HTTPError(400, "the body is not JSON") from None
            return model.model_validate(data)

        routes = {
            ("GET", "/info"): lambda: self.info().model_dump(mode="json"),
            ("GET", "/health"): lambda: {"ok": True},
            ("POST", "/episodes"): lambda: self.start_episode(body(EpisodeStart)).model_dump(
                mode="json"),
            ("GET", "/observe"): lambda: self.observe(params.get("episode_id")),
            ("GET", "/pose"): self.pose,
            ("POST", "/step"): lambda: self.step(body(StepRequest)).model_dump(mode="json"),
            ("POST", "/stop"): self.stop,
            ("POST", "/resume"): self.resume,
            ("POST", "/home"): self.home,
        }
        handler = routes.get((method, path))
        if handler is None:
            known = ", ".join(f"{m} {p}" for m, p in routes)
            raise _HTTPError(404, f"no route {method} {path}; routes: {known}")
        return handler()

    @staticmethod
    def _send(h: BaseHTTPRequestHandler, status: int, body: Any) -> None:
        data = json.dumps(body).encode()
        try:
            h.send_response(status)
            h.send_header("Content-Type", "application/json")
            h.send_header("Content-Length", str(len(data)))
            h.end_headers()
            h.wfile.write(data)
        except (BrokenPipeError, ConnectionResetError):  # the client left; its retry is safe
            pass


class _HTTPError(Exception):
    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status
        self.message = message
