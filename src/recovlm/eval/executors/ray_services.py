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
and image hashes, never images or keys) is small. The limit costs at most one round trip per
model call (:class:`ClusterRateLimiter`: settlements go one way; with only a cap on calls in
flight, none while a process reuses the slots it holds).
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
    waiting callers cost the actor nothing. Run as an async actor.

    A caller's settlements (the slot given back, the real usage) travel one way
    (:meth:`settle_many`, or with the caller's next :meth:`acquire`): they only free capacity,
    so a late one can hold a slot a little longer, never grant one too many. Waiters wake
    when a slot is given back rather than polling for it."""

    def __init__(self, rpm: float | None, tpm: float | None, max_concurrency: int | None,
                 lease_s: float = LEASE_S):
        self.requests = TokenBucket(rpm) if rpm else None
        self.tokens = TokenBucket(tpm) if tpm else None
        self.max_concurrency = max_concurrency
        self.lease_s = lease_s
        self.leases: dict[int, float] = {}  # lease id -> deadline (monotonic)
        self.ids = itertools.count(1)
        self.granted = 0
        self.settled = 0
        self.calls = 0
        self.peak = 0
        self.waited_s = 0.0
        self._freed: asyncio.Event | None = None

    def _reclaim(self) -> None:
        now = time.monotonic()
        for lease, deadline in list(self.leases.items()):
            if deadline < now:
                del self.leases[lease]

    def _settle(self, lease: int, estimated: int, actual: int) -> None:
        if self.leases.pop(lease, None) is not None:
            self.settled += 1
            if self._freed is not None:
                self._freed.set()
        if self.tokens and actual != estimated:
            if actual > estimated:
                self.tokens.take(actual - estimated)
            else:
                self.tokens.give(estimated - actual)

    async def acquire(self, tokens: int = 0,
                      settles: tuple[tuple[int, int, int], ...] = ()) -> int:
        """Settle ``settles`` (the caller's earlier leases), then wait for a concurrency
        slot, one request and ``tokens`` estimated tokens; returns the lease that a
        settlement gives back."""
        self.calls += 1
        for item in settles:
            self._settle(*item)
        t0 = time.monotonic()
        while True:  # the actor's event loop runs one coroutine at a time: no lock needed
            self._reclaim()
            wait = 0.0
            full = bool(self.max_concurrency and len(self.leases) >= self.max_concurrency)
            if self.requests:
                wait = max(wait, self.requests.wait_for(1))
            if self.tokens and tokens:
                wait = max(wait, self.tokens.wait_for(tokens))
            if wait <= 0 and not full:
                break
            if full:  # until a slot is given back (or the buckets' wait, or a lease expires)
                if self._freed is None:
                    self._freed = asyncio.Event()
                self._freed.clear()
                try:
                    await asyncio.wait_for(self._freed.wait(), timeout=max(wait, 0.25))
                except asyncio.TimeoutError:
                    pass
            else:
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
        self.calls += 1
        self._settle(lease, estimated, actual)

    async def settle_many(self, settles: tuple[tuple[int, int, int], ...]) -> None:
        """:meth:`settle` for each ``(lease, estimated, actual)``, in one call."""
        self.calls += 1
        for item in settles:
            self._settle(*item)

    async def stats(self) -> dict[str, Any]:
        return {"granted": self.granted, "settled": self.settled, "calls": self.calls,
                "in_flight": len(self.leases), "peak": self.peak,
                "waited_s": round(self.waited_s, 3)}


#: how long a process keeps a concurrency slot no call of its own is using before giving it
#: back (slot-only limits: no rpm or tpm), so a busy actor reuses its slots without a round
#: trip while an idle one frees them for the others
KEEP_S = 0.5


class ClusterRateLimiter:
    """What a worker's :class:`~recovlm.eval.ratelimit.RateLimitedClient` calls: ``acquire``
    and ``settle`` of the one :class:`RateLimitService` (each acquire is followed by exactly
    one settle, on success or error). Picklable: it holds only the actor's handle and its
    settings; one per actor process, shared by its episode threads.

    At most one round trip per model call: ``acquire`` waits for its lease; ``settle`` does
    not wait. It queues the settlement, which goes with this process's next ``acquire`` (any
    thread's: a busy actor asks every few tens of milliseconds) or, when none comes within
    ``flush_s``, on its own (one call, without waiting for the answer).

    With ``keep_s`` (the limit is only a cap on calls in flight: no rpm or tpm to charge per
    call) a settled slot stays with this process and the next call of any of its threads
    takes it without asking; a slot unused for ``keep_s`` is given back. The service still
    counts every slot a process holds, in use or kept, so the cluster never has more than
    the cap in flight; a slot is kept for at most half its lease (``lease_s``), so the
    service never takes back one still in use."""

    def __init__(self, actor: Any, flush_s: float = 0.05, keep_s: float = 0.0,
                 lease_s: float = LEASE_S):
        self.actor, self.flush_s, self.keep_s, self.lease_s = actor, flush_s, keep_s, lease_s
        self._init()

    def _init(self) -> None:
        self._local = threading.local()
        self._lock = threading.Lock()
        self._pending: list[tuple[int, int, int]] = []
        self._kept: list[tuple[int, float, float]] = []  # (lease, granted, last used)
        self._wake = threading.Event()
        self._flusher: threading.Thread | None = None
        self.asked = self.reused = 0

    def __getstate__(self) -> dict[str, Any]:
        return {"actor": self.actor, "flush_s": self.flush_s, "keep_s": self.keep_s,
                "lease_s": self.lease_s}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.actor = state["actor"]
        self.flush_s, self.keep_s = state.get("flush_s", 0.05), state.get("keep_s", 0.0)
        self.lease_s = state.get("lease_s", LEASE_S)
        self._init()

    def _take_pending(self) -> tuple[tuple[int, int, int], ...]:
        with self._lock:
            pending, self._pending = tuple(self._pending), []
        return pending

    def _leases(self) -> list[tuple[int, float]]:
        return self._local.__dict__.setdefault("leases", [])

    def _reuse(self) -> tuple[int, float] | None:
        """A slot this process keeps, young enough to use (an old one is given back)."""
        now = time.monotonic()
        with self._lock:
            while self._kept:
                lease, granted, _ = self._kept.pop()  # the most recently used
                if now - granted < self.lease_s / 2:
                    self.reused += 1
                    return lease, granted
                self._pending.append((lease, 0, 0))
        return None

    def acquire(self, tokens: int = 0) -> None:
        import ray

        kept = self._reuse() if self.keep_s else None
        if kept is not None:
            self._leases().append(kept)
            return
        # the settlements go with it (not sent again if it fails: the service is gone, or
        # the call reached it, and a token correction must not count twice)
        lease = ray.get(self.actor.acquire.remote(int(tokens), self._take_pending()))
        self.asked += 1
        self._leases().append((lease, time.monotonic()))

    def settle(self, estimated: int, actual: int) -> None:
        leases = self._leases()
        lease, granted = leases.pop() if leases else (0, 0.0)
        with self._lock:
            if self.keep_s and lease:
                self._kept.append((lease, granted, time.monotonic()))
            else:
                self._pending.append((lease, int(estimated), int(actual)))
            if self._flusher is None:
                self._flusher = threading.Thread(target=self._flush_loop, daemon=True,
                                                 name="recovlm-limit-settle")
                self._flusher.start()
        self._wake.set()

    def _flush_loop(self) -> None:
        """Send what no ``acquire`` carried within ``flush_s`` (one way), and give back the
        slots kept unused for ``keep_s``."""
        while True:
            self._wake.wait(timeout=self.keep_s if self._kept else None)
            self._wake.clear()
            time.sleep(self.flush_s)
            now = time.monotonic()
            with self._lock:
                idle = [k for k in self._kept if now - k[2] >= self.keep_s]
                if idle:
                    self._kept = [k for k in self._kept if now - k[2] < self.keep_s]
                    self._pending.extend((lease, 0, 0) for lease, _, _ in idle)
            self.flush()

    def flush(self) -> None:
        """Send the queued settlements now, without waiting for the answer."""
        pending = self._take_pending()
        if pending:
            try:
                self.actor.settle_many.remote(pending)
            except Exception:  # the service is gone (the sweep is ending): nothing to free
                pass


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
