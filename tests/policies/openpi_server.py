"""A stand-in for openpi's policy server (``scripts/serve_policy.py`` with
``WebsocketPolicyServer``), speaking its protocol on 127.0.0.1: on connect its metadata,
packed; then for each packed observation a packed reply with an action chunk. What it
answers is set per test (``chunk``, or ``behaviour``: ``sleep``, ``text``, ``close``,
``no_actions``, ``nan``), and it keeps every observation it received."""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
from websockets.sync.server import serve

from recovlm.policies.openpi_client import pack, unpack

#: the default answer: 10 rows of +1 cm along x (forward), no rotation, gripper open
DEFAULT_CHUNK = np.tile(np.array([0.01, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]), (10, 1))


class OpenPIServer:
    def __init__(self) -> None:
        self.chunk: np.ndarray = DEFAULT_CHUNK
        self.behaviour = "ok"
        self.observations: list[dict[str, Any]] = []
        self.metadata = {"policy": "stand-in pi05_libero", "action_horizon": 10}
        self._server = serve(self._handle, "127.0.0.1", 0, compression=None, max_size=None)
        self.url = f"ws://127.0.0.1:{self._server.socket.getsockname()[1]}"
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)
        self._thread.start()

    def _handle(self, ws) -> None:
        ws.send(pack(self.metadata))
        for message in ws:
            obs = unpack(message)
            self.observations.append(obs)
            if self.behaviour == "sleep":
                time.sleep(3)
            elif self.behaviour == "text":  # what openpi's server sends when the policy raises
                ws.send("Traceback (most recent call last):\n...\nValueError: bad image")
                continue
            elif self.behaviour == "close":
                ws.close()
                return
            reply: dict[str, Any] = {"actions": self.chunk, "policy_timing": {"infer_ms": 1.0}}
            if self.behaviour == "no_actions":
                reply = {"state": np.zeros(8)}
            elif self.behaviour == "nan":
                reply = {"actions": np.full((4, 7), np.nan)}
            ws.send(pack(reply))

    def close(self) -> None:
        self._server.shutdown()
        self._thread.join(timeout=5)
