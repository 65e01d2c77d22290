"""Token-bucket rate limits (requests and tokens per minute) and a client wrapper that obeys them.

The sweep runs many episodes at once; API providers cap both requests per minute (RPM) and
tokens per minute (TPM). :class:`RateLimiter` holds two token buckets that refill continuously;
:meth:`RateLimiter.acquire` blocks until one request and an *estimated* number of tokens fit,
and :meth:`RateLimiter.settle` corrects the token bucket with the usage the server reported.

How it is wired: the VLM policy calls its model through a :class:`~recovlm.vlm.base.VLMClient`;
``recovlm bench`` wraps that client in :class:`RateLimitedClient` (see
:func:`recovlm.eval.wiring.wrap_policy_client`), so the policy needs no hook. Each worker process
gets its own limiter with ``rpm / workers`` and ``tpm / workers``, so the sweep as a whole never
exceeds the limits (a conservative split: an idle worker's share is not lent to the others).
On a Ray cluster one actor holds the buckets for every worker instead
(:mod:`recovlm.eval.executors.ray_services`); the client wrapper is the same.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import Any

from pydantic import BaseModel

from recovlm.vlm.base import ImagePart, Message, VLMClient, VLMResponse

__all__ = ["TokenBucket", "RateLimiter", "RateLimitedClient", "estimate_request_tokens"]


class TokenBucket:
    """``capacity`` units, refilled at ``rate`` per second; ``wait_for(n)`` says how long until
    ``n`` units are there, ``take(n)`` spends them."""

    def __init__(self, per_minute: float, clock: Callable[[], float] = time.monotonic):
        if per_minute <= 0:
            raise ValueError(f"a rate limit must be positive, got {per_minute}")
        self.capacity = float(per_minute)
        self.rate = per_minute / 60.0
        self.level = self.capacity
        self.clock = clock
        self.t = clock()

    def _refill(self) -> None:
        now = self.clock()
        self.level = min(self.capacity, self.level + (now - self.t) * self.rate)
        self.t = now

    def wait_for(self, n: float) -> float:
        """Seconds until ``n`` units are available (0 if now). ``n`` above capacity is capped."""
        self._refill()
        n = min(n, self.capacity)
        return 0.0 if self.level >= n else (n - self.level) / self.rate

    def take(self, n: float) -> None:
        self._refill()
        self.level -= n  # may go negative: a debt repaid by the refill

    def give(self, n: float) -> None:
        self._refill()
        self.level = min(self.capacity, self.level + n)


class RateLimiter:
    """Thread-safe RPM and TPM limits; either may be ``None`` (unlimited)."""

    def __init__(self, rpm: float | None = None, tpm: float | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep):
        self.requests = TokenBucket(rpm, clock) if rpm else None
        self.tokens = TokenBucket(tpm, clock) if tpm else None
        self._lock = threading.Lock()
        self._sleep = sleep
        self.waited_s = 0.0

    def acquire(self, tokens: int = 0) -> None:
        """Block until one request (and ``tokens`` estimated tokens) may be sent."""
        while True:
            with self._lock:
                wait = 0.0
                if self.requests:
                    wait = max(wait, self.requests.wait_for(1))
                if self.tokens and tokens:
                    wait = max(wait, self.tokens.wait_for(tokens))
                if wait <= 0:
                    if self.requests:
                        self.requests.take(1)
                    if self.tokens and tokens:
                        self.tokens.take(tokens)
                    return
            # sleep in slices of at most 1 s (another thread may free capacity) and count
            # only what was slept, not the whole remaining wait at every slice
            pause = min(wait, 1.0)
            self.waited_s += pause
            self._sleep(pause)

    def settle(self, estimated: int, actual: int) -> None:
        """Correct the token bucket once the real usage is known."""
        if self.tokens and actual != estimated:
            with self._lock:
                if actual > estimated:
                    self.tokens.take(actual - estimated)
                else:
                    self.tokens.give(estimated - actual)


def image_tokens(width: int, height: int) -> int:
    """OpenAI's high-detail rule: fit 2048, shortest side 768, 170 per 512 tile + 85."""
    scale = min(1.0, 2048 / max(width, height))
    w, h = width * scale, height * scale
    scale = min(1.0, 768 / min(w, h))
    w, h = w * scale, h * scale
    return 85 + 170 * math.ceil(w / 512) * math.ceil(h / 512)


def estimate_request_tokens(messages: list[Message], max_side: int = 768) -> int:
    """A rough input-token count for a request: text at 4 characters a token, plus images."""
    total = 0
    for msg in messages:
        for part in msg.parts:
            if isinstance(part, ImagePart):
                shape = getattr(part.image, "shape", None)
                h, w = (shape[0], shape[1]) if shape is not None else (max_side, max_side)
                s = min(1.0, max_side / max(h, w))
                total += image_tokens(int(w * s), int(h * s))
            else:
                total += len(str(part)) // 4 + 1
        total += 4
    return total


class RateLimitedClient:
    """A :class:`VLMClient` that waits for the limiter before every call of ``inner``.

    ``RateLimitedClient(inner, rpm=500, tpm=30000)`` or with a shared ``limiter=``.
    """

    def __init__(self, inner: VLMClient, rpm: float | None = None, tpm: float | None = None,
                 limiter: RateLimiter | None = None, max_output_tokens: int = 300):
        self.inner = inner
        self.name = inner.name
        self.limiter = limiter or RateLimiter(rpm, tpm)
        self.max_output_tokens = max_output_tokens
        self.calls = 0

    def complete(self, messages: list[Message], schema: type[BaseModel] | None = None,
                 **params: Any) -> VLMResponse:
        estimate = estimate_request_tokens(messages) + self.max_output_tokens
        self.limiter.acquire(estimate)
        self.calls += 1
        try:
            response = self.inner.complete(messages, schema, **params)
        except BaseException:
            # every acquire is settled once: a cluster limiter's concurrency slot is given
            # back; the usage is unknown, so the estimate stays charged
            self.limiter.settle(estimate, estimate)
            raise
        if not response.cached:
            used = response.usage.input_tokens + response.usage.output_tokens
            self.limiter.settle(estimate, used)
        else:
            self.limiter.settle(estimate, 0)
        return response

    def __getattr__(self, name: str) -> Any:  # model_name, cache, close... of the inner client
        return getattr(self.inner, name)
