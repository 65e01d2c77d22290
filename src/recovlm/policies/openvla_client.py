"""Client for OpenVLA's REST deployment server (``vla-scripts/deploy.py`` of openvla).

The paper's VLA baseline runs OpenVLA-7B on a GPU machine; the benchmark talks to it over
HTTP so the simulator never needs torch or a GPU. The server takes
``{"image": uint8 HxWx3, "instruction": str, "unnorm_key": str}`` with arrays in json-numpy
form, and answers a 7-vector ``[dx, dy, dz, droll, dpitch, dyaw, gripper]``: a bare JSON list,
a json-numpy object (the server patches ``json``), or, with ``double_encode``, a JSON string
holding either. On any failure it answers the JSON string ``"error"`` with HTTP 200, so the
body must be checked, not just the status. Mapping the action into a task is done elsewhere.
"""

from __future__ import annotations

import base64
import json
import time
from typing import Any

import httpx
import numpy as np

from recovlm.vlm.base import VLMError
from recovlm.vlm.http import capped_transport
from recovlm.vlm.retry import (BadReplyError, RetryPolicy, call_with_retry,
                               classify_httpx_exception)

__all__ = ["OpenVLAClient", "OpenVLAError", "json_numpy_default", "json_numpy_hook",
           "ACTION_DIM", "DEFAULT_UNNORM_KEY"]

ACTION_DIM = 7
DEFAULT_UNNORM_KEY = "bridge_orig"  # the key of OpenVLA's own examples (BridgeData V2)


class OpenVLAError(VLMError):
    """The OpenVLA server failed or answered something that is not an action."""


def json_numpy_default(obj: Any) -> Any:
    """``json.dumps(default=...)`` hook writing arrays as the json-numpy package does."""
    if isinstance(obj, (np.ndarray, np.generic)):
        arr = np.asarray(obj)
        return {"__numpy__": base64.b64encode(np.ascontiguousarray(arr).tobytes()).decode(),
                "dtype": np.lib.format.dtype_to_descr(arr.dtype), "shape": list(arr.shape)}
    raise TypeError(f"Object of type {type(obj).__name__} is not JSON serializable")


def json_numpy_hook(dct: dict[str, Any]) -> Any:
    """``json.loads(object_hook=...)`` hook reading json-numpy arrays back."""
    if "__numpy__" in dct:
        arr = np.frombuffer(base64.b64decode(dct["__numpy__"]),
                            np.lib.format.descr_to_dtype(dct["dtype"]))
        shape = dct.get("shape")
        return arr.reshape(shape) if shape else arr[0]
    return dct


class OpenVLAClient:
    """``act(image, instruction) -> np.ndarray`` of shape (7,), float64."""

    def __init__(self, url: str = "http://127.0.0.1:8000", *,
                 unnorm_key: str | None = DEFAULT_UNNORM_KEY, timeout: float = 60.0,
                 retry: RetryPolicy | None = None, double_encode: bool = False,
                 http_client: httpx.Client | None = None) -> None:
        self.url = url.rstrip("/")
        self.unnorm_key = unnorm_key
        self.double_encode = double_encode
        self.retry = retry or RetryPolicy()
        self.timeout = float(timeout)  # per request; the retry budget caps it further
        self._http = http_client or httpx.Client(timeout=timeout, transport=capped_transport(httpx))
        self._own_http = http_client is None
        self.last_latency_s = 0.0
        self.last_request_bytes = 0

    def __repr__(self) -> str:
        return f"OpenVLAClient(url={self.url!r}, unnorm_key={self.unnorm_key!r})"

    def __enter__(self) -> "OpenVLAClient":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        if self._own_http:
            self._http.close()

    def payload(self, image: np.ndarray, instruction: str,
                unnorm_key: str | None = None) -> bytes:
        """The JSON body for ``POST /act``."""
        if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3:
            shape = getattr(image, "shape", None)
            raise ValueError(f"OpenVLA needs an RGB image array HxWx3, got shape {shape}")
        if image.dtype != np.uint8:
            raise ValueError(f"OpenVLA needs a uint8 image, got dtype {image.dtype}")
        if not isinstance(instruction, str) or not instruction.strip():
            raise ValueError("OpenVLA needs a non-empty instruction string")
        body: dict[str, Any] = {"image": np.ascontiguousarray(image),
                                "instruction": instruction}
        key = unnorm_key if unnorm_key is not None else self.unnorm_key
        if key is not None:
            body["unnorm_key"] = key
        text = json.dumps(body, default=json_numpy_default)
        if self.double_encode:  # deploy.py's fallback when json-numpy is hard to install
            text = json.dumps({"encoded": text})
        return text.encode()

    def act(self, image: np.ndarray, instruction: str,
            unnorm_key: str | None = None) -> np.ndarray:
        data = self.payload(image, instruction, unnorm_key)

        def once(timeout: float) -> np.ndarray:
            r = self._http.post(f"{self.url}/act", content=data, timeout=timeout,
                                headers={"Content-Type": "application/json"})
            r.raise_for_status()
            try:  # a 200 that is not an action is no answer: retried like a 5xx
                return self.parse_action(r.content)
            except OpenVLAError as err:
                raise BadReplyError(str(err)) from None

        t0 = time.perf_counter()
        try:
            action = call_with_retry(once, self.retry, classify_httpx_exception,
                                     what=f"OpenVLA request to {self.url}/act",
                                     timeout_s=self.timeout)
        except OpenVLAError:
            raise
        except VLMError as err:  # retries spent: the outage, as the OpenVLA error it is
            raise OpenVLAError(str(err)) from None
        self.last_latency_s = time.perf_counter() - t0
        self.last_request_bytes = len(data)
        return action

    @staticmethod
    def parse_action(content: bytes | str) -> np.ndarray:
        """A (7,) float64 action from a reply body, or :class:`OpenVLAError`."""
        try:
            value = json.loads(content, object_hook=json_numpy_hook)
        except ValueError as e:
            raise OpenVLAError(f"OpenVLA server reply is not JSON: {content[:200]!r}") from e
        if isinstance(value, str):
            if value.strip().lower() == "error":
                raise OpenVLAError(
                    "OpenVLA server answered \"error\": it failed on the request (see the "
                    "server log); it expects {'image': uint8 HxWx3, 'instruction': str, "
                    "'unnorm_key': a dataset key the model knows}")
            try:  # double-encoded reply: a JSON string holding the action
                value = json.loads(value, object_hook=json_numpy_hook)
            except ValueError as e:
                raise OpenVLAError(f"OpenVLA server answered a string that is not an "
                                   f"action: {value[:200]!r}") from e
        if isinstance(value, dict) and "action" in value:
            value = value["action"]
        if isinstance(value, dict):
            raise OpenVLAError(f"OpenVLA server reply is not an action: {str(value)[:200]}")
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise OpenVLAError(f"OpenVLA action contains non-numbers: {str(value)[:200]}") \
                from e
        arr = arr.reshape(-1) if arr.ndim == 2 and arr.shape[0] == 1 else arr
        if arr.shape != (ACTION_DIM,):
            raise OpenVLAError(f"OpenVLA action must have {ACTION_DIM} numbers "
                               f"[dx, dy, dz, droll, dpitch, dyaw, gripper], got shape "
                               f"{arr.shape}")
        if not np.all(np.isfinite(arr)):
            names = ("dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper")
            values = ", ".join(f"{n}={v!r}" for n, v in zip(names, arr.tolist()))
            raise OpenVLAError(f"OpenVLA action has non-finite values (NaN or infinity): "
                               f"{values}")
        return arr
