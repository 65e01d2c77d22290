"""The two things every node of a Ray sweep must share, each one actor on the driver's node:
the **rate limit** (:class:`RateLimitService`) and the **response cache**
(:class:`CacheService`); and the proxies the workers hold (:class:`ClusterRateLimiter`,
:class:`ClusterCache`), which speak the interfaces of :class:`~recovlm.eval.ratelimit.RateLimiter`
and :class:`~recovlm.vlm.cache.ResponseCache`, so the policy and its clients do not know
they run on a cluster.

Why one actor each, not one per node: a provider's RPM/TPM caps the account, not the machine,
so the limit must be a single set of token buckets (split per node it would waste the share of
an idle node, or, summed, exceed the cap when nodes join). The cache is the driver's SQLite file
served by one actor rather than per-node files merged at the end because (a) a hit recorded on
one node must be a hit on every node at once, in the same sweep (repeats and reruns ask the same
question on whichever node they land), (b) ``--cache-mode replay`` then needs no file, no key
and no network on any worker node, only the actor, (c) SQLite must not be shared over a network
filesystem, and one writer is simplest. Its cost is one round trip to the driver's node per
model call (about a millisecond against a model's hundreds), and an entry (text, usage, prompts
and image hashes, never images or keys) is small.
"""

from __future__ import annotations

import asyncio
import itertools
import threading
import time
from pathlib import Path
from typing import Any

from recovlm.eval.ratelimit import TokenBucket
from recovlm.vlm.cache import CacheMode, ResponseCache
from recovlm.vlm.base import VLMResponse

#: a concurrency slot not given back within this many seconds is taken back (its caller's
#: process was killed mid-call): longer than any model call with its retries
LEASE_S = 900.0


class RateLimitService:
    """One set of token buckets (requests and tokens per minute) and one cap on model calls in
    flight, for every worker of the cluster; the logic of
    :class:`~recovlm.eval.ratelimit.RateLimiter`, awaited instead of slept, so thousands of
    waiting callers cost the actor nothing. Run as an async actor."""

    def __init__(self, rpm: float | None, tpm: float | None, max_concurrency: int | None,
                 lease_s: float = LEASE_S):
        self.requests = TokenBucket(rpm) if rpm else None
        self.tokens = TokenBucket(tpm) if tpm else None
        self.max_concurrency = max_concurrency
        self.lease_s = lease_s
        self.leases: dict[int, float] = {}  # lease id -> deadline (monotonic)
        self.ids = itertools.count(1)
        self.granted = 0
        self.peak = 0
        self.waited_s = 0.0

    def _reclaim(self) -> None:
        now = time.monotonic()
        for lease, deadline in list(self.leases.items()):
            if deadline < now:
                del self.leases[lease]

    async def acquire(self, tokens: int = 0) -> int:
        """Wait for a concurrency slot, one request and ``tokens`` estimated tokens; returns
        the lease that :meth:`settle` gives back."""
        t0 = time.monotonic()
        while True:  # the actor's event loop runs one coroutine at a time: no lock needed
            self._reclaim()
            wait = 0.0
            if self.max_concurrency and len(self.leases) >= self.max_concurrency:
                wait = 0.01
            if self.requests:
                wait = max(wait, self.requests.wait_for(1))
            if self.tokens and tokens:
                wait = max(wait, self.tokens.wait_for(tokens))
            if wait <= 0:
                break
            await asyncio.sleep(min(wait, 0.25))
        if self.requests:
            self.requests.take(1)
        if self.tokens and tokens:
            self.tokens.take(tokens)
        lease = next(self.ids)
        self.leases[lease] = time.monotonic() + self.lease_s
        self.granted += 1
        self.peak = max(self.peak, len(self.leases))
        self.waited_s += time.monotonic() - t0
        return lease

    async def settle(self, lease: int, estimated: int, actual: int) -> None:
        """Give the slot back and correct the token bucket with the usage the server reported."""
        self.leases.pop(lease, None)
        if self.tokens and actual != estimated:
            if actual > estimated:
                self.tokens.take(actual - estimated)
            else:
                self.tokens.give(estimated - actual)

    async def stats(self) -> dict[str, Any]:
        return {"granted": self.granted, "in_flight": len(self.leases), "peak": self.peak,
                "waited_s": round(self.waited_s, 3)}


class ClusterRateLimiter:
    """What a worker's :class:`~recovlm.eval.ratelimit.RateLimitedClient` calls: ``acquire``
    and ``settle`` of the one :class:`RateLimitService` (each acquire is followed by exactly
    one settle, on success or error). Picklable: it holds only the actor's handle."""

    def __init__(self, actor: Any):
        self.actor = actor
        self._local = threading.local()

    def __getstate__(self) -> dict[str, Any]:
        return {"actor": self.actor}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.actor = state["actor"]
        self._local = threading.local()

    def acquire(self, tokens: int = 0) -> None:
        import ray

        lease = ray.get(self.actor.acquire.remote(int(tokens)))
        self._local.__dict__.setdefault("leases", []).append(lease)

    def settle(self, estimated: int, actual: int) -> None:
        import ray

        leases = self._local.__dict__.get("leases") or [0]
        ray.get(self.actor.settle.remote(leases.pop(), int(estimated), int(actual)))


class CacheService:
    """The driver's :class:`~recovlm.vlm.cache.ResponseCache` file, served to every node
    (a threaded actor pinned to the driver's node, so the path is the driver's)."""

    def __init__(self, path: str, mode: CacheMode):
        self.cache = ResponseCache(path, mode)

    def get(self, key: str) -> VLMResponse | None:
        return self.cache.get(key)

    def put(self, key: str, material: dict[str, Any], response: VLMResponse) -> None:
        self.cache.put(key, material, response)

    def stats(self) -> dict[str, int]:
        return {"hits": self.cache.hits, "misses": self.cache.misses,
                "writes": self.cache.writes, "entries": len(self.cache)}


class ClusterCache(ResponseCache):
    """A :class:`~recovlm.vlm.cache.ResponseCache` whose entries live in a
    :class:`CacheService`: ``get`` and ``put`` are calls to it, so
    :class:`~recovlm.vlm.cache.CachedClient` works unchanged on any node. A ``put`` returns
    once the entry is in the driver's file: the next ``get`` anywhere finds it."""

    def __init__(self, actor: Any, path: str, mode: CacheMode):  # no file here: the actor's
        self.actor, self.path, self.mode = actor, Path(path), mode
        self._lock = threading.Lock()
        self.hits = self.misses = self.writes = 0

    def __reduce__(self) -> Any:
        return (ClusterCache, (self.actor, str(self.path), self.mode))

    def get(self, key: str) -> VLMResponse | None:
        import ray

        hit = ray.get(self.actor.get.remote(key))
        with self._lock:
            if hit is None:
                self.misses += 1
            else:
                self.hits += 1
        return hit

    def put(self, key: str, material: dict[str, Any], resp: VLMResponse) -> None:
        import ray

        ray.get(self.actor.put.remote(key, material, resp))
        with self._lock:
            self.writes += 1

    def __len__(self) -> int:
        import ray

        return int(ray.get(self.actor.stats.remote())["entries"])

    def close(self) -> None:
        return None
