"""Fake HTTP servers that speak the real wire formats, so tests drive the real SDKs.

The OpenAI-compatible server answers ``POST /v1/chat/completions``, the Anthropic one
``POST /v1/messages`` and the OpenVLA one ``POST /act`` (the ``vla-scripts/deploy.py`` REST
server). Each runs a stdlib ``ThreadingHTTPServer`` on 127.0.0.1 with a free port, records every
request it receives, and answers from a script: a queue of replies, then a default. A reply
can be a status code with headers (429 + Retry-After, 500, 401), a delay (to trigger client
timeouts), or a body; it can also misbehave the way proxies and overloaded servers do: close
the connection mid-body (``cut_at``) or trickle the body a few bytes at a time (``trickle_s``).
:func:`fault_reply` names the faults the reliability tests inject (``FAULTS``). Fixtures
``openai_server``, ``anthropic_server`` and ``openvla_server`` start one per test and stop it
at teardown.

Use from any test folder: ``tests/conftest.py`` lists this module in ``pytest_plugins``.
"""

from __future__ import annotations

import base64
import gzip
import json
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any, Callable, Iterator

import numpy as np
import pytest

__all__ = [
    "Reply", "RecordedRequest", "FakeServer", "chat_reply", "anthropic_reply",
    "json_numpy_encode", "json_numpy_decode", "openai_error", "anthropic_error",
    "make_openai_server", "make_anthropic_server", "make_openvla_server", "FAULTS",
    "OUTAGE_FAULTS", "fault_reply",
]


@dataclass
class Reply:
    """One scripted answer. ``body``: dict/list -> JSON, str/bytes -> sent as is."""

    status: int = 200
    body: Any = None
    headers: dict[str, str] = field(default_factory=dict)
    delay_s: float = 0.0
    cut_at: int | None = None  # send this many body bytes of a full Content-Length, then close
    trickle_s: float = 0.0  # pause between chunks of 8 body bytes


@dataclass
class RecordedRequest:
    method: str
    path: str
    headers: dict[str, str]
    body: bytes

    @property
    def json(self) -> Any:
        return json.loads(self.body) if self.body else None


Script = Reply | str | dict | list | Callable[["RecordedRequest"], Any]


def chat_reply(content: str, *, prompt_tokens: int = 11, completion_tokens: int = 7,
               model: str = "fake-model", finish_reason: str = "stop") -> Reply:
    """A proper ``chat.completion`` object, as an OpenAI-compatible server sends it."""
    return Reply(body={
        "id": "chatcmpl-fake",
        "object": "chat.completion",
        "created": int(time.time()),
        "model": model,
        "choices": [{
            "index": 0,
            "message": {"role": "assistant", "content": content},
            "finish_reason": finish_reason,
            "logprobs": None,
        }],
        "usage": {"prompt_tokens": prompt_tokens, "completion_tokens": completion_tokens,
                  "total_tokens": prompt_tokens + completion_tokens},
    })


def anthropic_reply(text: str | None = None, *, tool_input: dict | None = None,
                    tool_name: str = "answer", input_tokens: int = 13, output_tokens: int = 5,
                    model: str = "claude-fake") -> Reply:
    """A Messages API ``message`` object with a text block and/or a tool_use block."""
    content: list[dict] = []
    if text is not None:
        content.append({"type": "text", "text": text})
    if tool_input is not None:
        content.append({"type": "tool_use", "id": "toolu_fake", "name": tool_name,
                        "input": tool_input})
    return Reply(body={
        "id": "msg_fake", "type": "message", "role": "assistant", "model": model,
        "content": content,
        "stop_reason": "tool_use" if tool_input is not None else "end_turn",
        "stop_sequence": None,
        "usage": {"input_tokens": input_tokens, "output_tokens": output_tokens},
    })


def json_numpy_encode(obj: Any) -> Any:
    """Encode arrays the json-numpy way, independently of the client under test."""
    if isinstance(obj, np.ndarray):
        return {"__numpy__": base64.b64encode(obj.tobytes(order="C")).decode(),
                "dtype": np.lib.format.dtype_to_descr(obj.dtype), "shape": list(obj.shape)}
    if isinstance(obj, dict):
        return {k: json_numpy_encode(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_numpy_encode(v) for v in obj]
    return obj


def json_numpy_decode(obj: Any) -> Any:
    if isinstance(obj, dict):
        if "__numpy__" in obj:
            arr = np.frombuffer(base64.b64decode(obj["__numpy__"]),
                                np.lib.format.descr_to_dtype(obj["dtype"]))
            return arr.reshape(obj["shape"]) if obj["shape"] else arr[0]
        return {k: json_numpy_decode(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [json_numpy_decode(v) for v in obj]
    return obj


class _QuietServer(ThreadingHTTPServer):
    """A client that hangs up (a timeout test's, on purpose) is not an error of the server:
    no traceback on stderr for it; anything else is printed as before."""

    def handle_error(self, request, client_address) -> None:
        import sys

        if not isinstance(sys.exc_info()[1], (ConnectionResetError, BrokenPipeError)):
            super().handle_error(request, client_address)


class FakeServer:
    """A scripted HTTP server in a background thread; see the module docstring."""

    def __init__(self, routes: dict[str, Callable[[str], Reply]], default: Script) -> None:
        self._routes = routes  # path -> how a bare string reply is wrapped for this API
        self.default: Script = default
        self.requests: list[RecordedRequest] = []
        self._queue: deque[Script] = deque()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        server = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"
            disable_nagle_algorithm = True  # else headers/body writes meet delayed ACKs: 40 ms

            def log_message(self, *args: Any) -> None:  # keep test output clean
                pass

            def do_GET(self) -> None:
                server._handle(self, "GET")

            def do_POST(self) -> None:
                server._handle(self, "POST")

        self._httpd = _QuietServer(("127.0.0.1", 0), Handler)
        self._httpd.daemon_threads = True
        self.port = self._httpd.server_address[1]
        self._thread = threading.Thread(target=self._httpd.serve_forever,
                                        kwargs={"poll_interval": 0.05}, daemon=True)
        self._thread.start()

    # -- scripting -----------------------------------------------------------------------
    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def push(self, *replies: Script) -> "FakeServer":
        """Queue replies, answered in order; after the queue, ``default`` answers."""
        with self._lock:
            self._queue.extend(replies)
        return self

    @property
    def bodies(self) -> list[Any]:
        return [r.json for r in self.requests]

    def close(self) -> None:
        self._stop.set()
        self._httpd.shutdown()
        self._httpd.server_close()
        self._thread.join(timeout=5)

    # -- serving -------------------------------------------------------------------------
    def _handle(self, h: BaseHTTPRequestHandler, method: str) -> None:
        length = int(h.headers.get("Content-Length") or 0)
        body = h.rfile.read(length) if length else b""
        path = h.path.split("?", 1)[0]
        req = RecordedRequest(method, path, {k.lower(): v for k, v in h.headers.items()}, body)
        wrap = self._routes.get(path)
        if wrap is None:
            self._send(h, Reply(404, {"error": {"message": f"no route {path}"}}))
            return
        with self._lock:
            self.requests.append(req)
            script = self._queue.popleft() if self._queue else self.default
        reply = self._resolve(script, req, wrap)
        if reply.delay_s and self._stop.wait(reply.delay_s):
            return
        self._send(h, reply, self._stop)

    @staticmethod
    def _resolve(script: Script, req: RecordedRequest, wrap: Callable[[str], Reply]) -> Reply:
        if callable(script) and not isinstance(script, Reply):
            script = script(req)
        if isinstance(script, Reply):
            return script
        if isinstance(script, str):
            return wrap(script)
        return Reply(body=script)

    @staticmethod
    def _send(h: BaseHTTPRequestHandler, reply: Reply, stop: threading.Event | None = None) -> None:
        body = reply.body
        if isinstance(body, bytes):
            data, ctype = body, "application/octet-stream"
        elif isinstance(body, str):
            data, ctype = body.encode(), "text/plain"
        else:
            data, ctype = json.dumps(body).encode(), "application/json"
        try:
            h.send_response(reply.status)
            h.send_header("Content-Type", reply.headers.get("Content-Type", ctype))
            h.send_header("Content-Length", str(len(data)))
            for k, v in reply.headers.items():
                if k.lower() != "content-type":
                    h.send_header(k, v)
            h.end_headers()
            if reply.cut_at is not None:  # a proxy that drops the connection mid-body
                h.wfile.write(data[:reply.cut_at])
                h.wfile.flush()
                h.close_connection = True
                h.connection.shutdown(2)
                return
            if reply.trickle_s:  # an overloaded server: every read gets a few bytes, slowly
                h.wfile.flush()
                for i in range(0, len(data), 8):
                    if stop is not None and stop.wait(reply.trickle_s):
                        return
                    h.wfile.write(data[i:i + 8])
                    h.wfile.flush()
                return
            h.wfile.write(data)
        except (BrokenPipeError, ConnectionResetError, OSError):  # client gave up (timeouts)
            pass


def _openai_error(status: int, message: str, type_: str) -> Reply:
    return Reply(status, {"error": {"message": message, "type": type_, "code": None}})


def openai_error(status: int, message: str = "fake error", *, retry_after: str | None = None
                 ) -> Reply:
    """An error reply shaped like OpenAI's (``{"error": {...}}``), optionally with Retry-After."""
    reply = _openai_error(status, message, "rate_limit_error" if status == 429 else "error")
    if retry_after is not None:
        reply.headers["Retry-After"] = retry_after
    return reply


def anthropic_error(status: int, message: str = "fake error", *,
                    retry_after: str | None = None) -> Reply:
    kind = {401: "authentication_error", 429: "rate_limit_error", 529: "overloaded_error"}
    reply = Reply(status, {"type": "error", "error": {"type": kind.get(status, "api_error"),
                                                      "message": message}})
    if retry_after is not None:
        reply.headers["retry-after"] = retry_after
    return reply


#: the faults the reliability suite injects (tests/test_faults.py, docs/reliability.md)
FAULTS = ("500", "401", "timeout", "mid-body-close", "html-200", "empty-choices", "wrong-enum",
          "slow-trickle", "content-not-text", "gzip-bomb")
#: the faults that are outages (no answer from the model); "wrong-enum" is an answer that
#: fails validation: a parse failure, which is a result
OUTAGE_FAULTS = tuple(f for f in FAULTS if f != "wrong-enum")


_GZIP_BOMB = gzip.compress(b" " * (64 << 20), compresslevel=9)


def fault_reply(fault: str, *, delay_s: float = 5.0) -> Reply:
    """One misbehaving reply of an OpenAI-compatible server, by name (see ``FAULTS``)."""
    if fault == "500":
        return openai_error(500, "internal server error")
    if fault == "401":
        return openai_error(401, "invalid api key")
    if fault == "timeout":
        return Reply(body=chat_reply('{"action": "stop"}').body, delay_s=delay_s)
    if fault == "mid-body-close":
        return Reply(body=chat_reply('{"action": "stop"}').body, cut_at=40)
    if fault == "html-200":
        return Reply(body="<html><body><h1>502 Bad Gateway</h1>nginx</body></html>",
                     headers={"Content-Type": "text/html"})
    if fault == "empty-choices":
        reply = chat_reply("unused")
        reply.body["choices"] = []
        return reply
    if fault == "wrong-enum":
        return chat_reply('{"action": "sideways", "detected": "maybe", "failure_type": "x"}')
    if fault == "slow-trickle":
        return Reply(body=chat_reply('{"action": "stop"}').body, trickle_s=0.5)
    if fault == "content-not-text":  # a 200 that parses, with a number for its content
        reply = chat_reply("unused")
        reply.body["choices"][0]["message"]["content"] = 12345
        return reply
    if fault == "gzip-bomb":  # 64 KiB on the wire, 64 MiB inflated: over the reply cap
        return Reply(body=_GZIP_BOMB, headers={"Content-Type": "application/json",
                                               "Content-Encoding": "gzip"})
    raise ValueError(f"unknown fault {fault!r}; known: {FAULTS}")


def make_openai_server() -> FakeServer:
    return FakeServer({"/v1/chat/completions": chat_reply, "/chat/completions": chat_reply},
                      default="OK")


def make_anthropic_server() -> FakeServer:
    return FakeServer({"/v1/messages": lambda text: anthropic_reply(text)}, default="OK")


def _openvla_default(req: RecordedRequest) -> Reply:
    return Reply(body=[0.01, -0.02, 0.03, 0.0, 0.0, 0.1, 1.0])


def make_openvla_server() -> FakeServer:
    def as_json_string(text: str) -> Reply:  # deploy.py answers e.g. the JSON string "error"
        return Reply(body=json.dumps(text).encode(), headers={"Content-Type": "application/json"})

    return FakeServer({"/act": as_json_string}, default=_openvla_default)


@pytest.fixture
def openai_server() -> Iterator[FakeServer]:
    """An OpenAI-compatible server; ``base_url`` is ``openai_server.url + "/v1"``."""
    server = make_openai_server()
    try:
        yield server
    finally:
        server.close()


@pytest.fixture
def anthropic_server() -> Iterator[FakeServer]:
    """An Anthropic Messages server; pass ``anthropic_server.url`` as ``base_url``."""
    server = make_anthropic_server()
    try:
        yield server
    finally:
        server.close()


@pytest.fixture
def openvla_server() -> Iterator[FakeServer]:
    """An OpenVLA deploy.py server (``POST /act``); default answer is a fixed 7-vector."""
    server = make_openvla_server()
    try:
        yield server
    finally:
        server.close()
