"""Client of openpi's policy server protocol (``scripts/serve_policy.py`` of openpi: pi0, pi0-FAST,
pi0.5; the same protocol is served by vla-eval, starVLA and vLLM-Omni).

The protocol, as ``openpi_client.websocket_client_policy`` speaks it: one WebSocket
connection; on connect the server sends its metadata (a msgpack map); then each request is
an observation (a map of strings to arrays and the ``prompt``) packed with
``openpi_client.msgpack_numpy`` (arrays as ``{__ndarray__, data, dtype, shape}``), and each
reply is the packed result, whose ``actions`` is an action chunk of shape (horizon, dim). A
server that fails answers a text frame with its traceback instead of bytes.

The message format is the ``openpi-client`` package's own (:mod:`openpi_client.msgpack_numpy`);
the connection is opened here rather than by its ``WebsocketClientPolicy``, so that every
wait has a timeout and every failure is an :class:`OpenPIError` naming the server: a server
that never answers, a dropped connection, a text frame, a reply with no action chunk. Those
are :class:`~recovlm.vlm.base.VLMError`: the episode in flight is not recorded and the run
stops, resumable, as for a model outage.
"""

from __future__ import annotations

import time
from contextlib import ExitStack
from typing import Any

import numpy as np

from recovlm.vlm.base import VLMError

__all__ = ["OpenPIClient", "OpenPIError", "pack", "unpack"]


class OpenPIError(VLMError):
    """The openpi server failed, went away or answered something that is not an action chunk."""


def _msgpack_numpy():
    try:
        from openpi_client import msgpack_numpy
    except ImportError as err:  # the [openpi] extra
        raise OpenPIError("--policy openpi needs the openpi-client package: "
                          "bash scripts/setup.sh openpi (or pip install --no-deps "
                          "openpi-client msgpack websockets)") from err
    return msgpack_numpy


def pack(obj: Any) -> bytes:
    """``obj`` in openpi's wire format (msgpack, arrays as openpi-client packs them)."""
    return _msgpack_numpy().packb(obj)


def unpack(data: bytes) -> Any:
    return _msgpack_numpy().unpackb(data)


class OpenPIClient:
    """``infer(observation) -> {"actions": (horizon, dim) array, ...}`` over one WebSocket.

    The connection opens at the first request (a dry run or a plan never needs the server)
    and is kept for the episodes that follow; ``timeout`` bounds each reply, ``connect_timeout``
    the opening handshake."""

    def __init__(self, url: str = "ws://127.0.0.1:8000", *, timeout: float = 60.0,
                 connect_timeout: float = 10.0, api_key: str | None = None) -> None:
        if not url.startswith(("ws://", "wss://")):
            raise ValueError(f"--openpi-url must be a ws:// or wss:// URL, got {url!r}")
        self.url = url
        self.timeout, self.connect_timeout = float(timeout), float(connect_timeout)
        self._api_key = api_key
        self._ws: Any = None
        self._stack: ExitStack | None = None
        self.metadata: dict[str, Any] = {}
        self.last_latency_s = 0.0
        self.last_request_bytes = 0

    def _connect(self) -> None:
        from websockets.exceptions import WebSocketException
        from websockets.sync.client import connect

        headers = {"Authorization": f"Api-Key {self._api_key}"} if self._api_key else None
        self._stack = ExitStack()  # connect() is a context manager: closed by close()
        try:
            self._ws = self._stack.enter_context(connect(
                self.url, compression=None, max_size=None, open_timeout=self.connect_timeout,
                additional_headers=headers))
            self.metadata = self._unpacked(self._ws.recv(timeout=self.connect_timeout),
                                           "its metadata")
        except TimeoutError:
            raise self._broken(f"sent no metadata within {self.connect_timeout:g} s of "
                               "connecting") from None
        except (OSError, WebSocketException) as err:
            self.close()
            raise OpenPIError(f"cannot connect to the openpi server at {self.url}: "
                              f"{type(err).__name__}: {err}") from None

    def _broken(self, what: str) -> OpenPIError:
        """The connection closed (a late or partial reply must not answer the next request)
        and the error saying what the server at ``url`` did."""
        self.close()
        return OpenPIError(f"openpi server at {self.url} {what}")

    def _unpacked(self, frame: Any, what: str) -> Any:
        if isinstance(frame, str):  # the server's error: its traceback as text
            raise OpenPIError(f"openpi server at {self.url} failed instead of sending {what}: "
                              f"{frame.strip().splitlines()[-1][:300] if frame.strip() else '(empty)'}")
        try:
            return unpack(frame)
        except OpenPIError:
            raise
        except Exception as err:  # msgpack's errors: not one class
            raise OpenPIError(f"openpi server at {self.url} sent {what} that is not "
                              f"msgpack ({type(err).__name__}: {err})") from None

    def infer(self, observation: dict[str, Any]) -> dict[str, Any]:
        """One request: the observation packed, the reply checked (``actions`` a finite 2-D
        number array)."""
        from websockets.exceptions import ConnectionClosed, WebSocketException

        if self._ws is None:
            self._connect()
        data = pack(observation)
        t0 = time.perf_counter()
        try:
            self._ws.send(data)
            frame = self._ws.recv(timeout=self.timeout)
        except TimeoutError:
            raise self._broken(f"did not answer within {self.timeout:g} s") from None
        except ConnectionClosed as err:
            raise self._broken(f"closed the connection ({err})") from None
        except (OSError, WebSocketException) as err:
            raise self._broken(f"failed: {type(err).__name__}: {err}") from None
        self.last_latency_s = time.perf_counter() - t0
        self.last_request_bytes = len(data)
        reply = self._unpacked(frame, "an action chunk")
        actions = self._actions(reply)
        return {**reply, "actions": actions}

    def _actions(self, reply: Any) -> np.ndarray:
        if not isinstance(reply, dict) or "actions" not in reply:
            keys = sorted(map(str, reply)) if isinstance(reply, dict) else type(reply).__name__
            raise OpenPIError(f"openpi server at {self.url} answered without an action "
                              f"chunk ('actions'): {keys}")
        try:
            actions = np.asarray(reply["actions"], dtype=float)
        except (TypeError, ValueError):
            raise OpenPIError(f"openpi server at {self.url}: 'actions' is not an array of "
                              "numbers") from None
        if actions.ndim == 1:
            actions = actions[None, :]
        if actions.ndim != 2 or actions.shape[0] == 0 or actions.shape[1] < 3:
            raise OpenPIError(f"openpi server at {self.url}: 'actions' has shape "
                              f"{actions.shape}, not (horizon, dim >= 3)")
        if not np.isfinite(actions).all():
            raise OpenPIError(f"openpi server at {self.url}: 'actions' holds NaN or inf")
        return actions

    def close(self) -> None:
        if self._stack is not None:
            try:
                self._stack.close()
            except Exception:  # closing a broken socket: nothing left to do
                pass
        self._ws, self._stack = None, None
