from __future__ import annotations

import email.utils
import random

import httpx
import pytest

from recovlm.vlm.base import AuthenticationError, VLMError
from recovlm.vlm.retry import (Failure, RetryPolicy, call_with_retry, classify_httpx_exception,
                               classify_status, parse_retry_after, scrub)


class Flaky:
    def __init__(self, failures: list[Failure], result: str = "ok") -> None:
        self.failures = list(failures)
        self.calls = 0
        self.result = result

    def __call__(self) -> str:
        self.calls += 1
        if self.failures:
            raise _Boom(self.failures.pop(0))
        return self.result


class _Boom(Exception):
    def __init__(self, failure: Failure) -> None:
        super().__init__(failure.message)
        self.failure = failure


def classify(exc: BaseException) -> Failure | None:
    return exc.failure if isinstance(exc, _Boom) else None


def test_parse_retry_after_forms():
    assert parse_retry_after({"Retry-After": "3"}) == 3.0
    assert parse_retry_after({"retry-after": "1.5"}) == 1.5
    assert parse_retry_after({"retry-after-ms": "250", "retry-after": "9"}) == 0.25
    now = 1_700_000_000.0
    date = email.utils.formatdate(now + 7, usegmt=True)
    assert parse_retry_after({"Retry-After": date}, now=now) == pytest.approx(7, abs=1)
    assert parse_retry_after({"Retry-After": "garbage"}) is None
    assert parse_retry_after({}) is None
    assert parse_retry_after({"Retry-After": "-4"}) == 0.0


def test_classify_status():
    assert classify_status(429, {"Retry-After": "2"}, "m").retry_after_s == 2.0
    assert classify_status(503, None, "m").kind == "retry"
    assert classify_status(401, None, "m").kind == "auth"
    assert classify_status(403, None, "m").kind == "auth"
    assert classify_status(400, None, "m").kind == "fatal"


def test_full_jitter_backoff_bounds():
    p = RetryPolicy(base_delay_s=1.0, max_delay_s=5.0, rng=random.Random(1))
    for attempt in range(1, 8):
        cap = min(5.0, 2.0 ** (attempt - 1))
        for _ in range(50):
            assert 0.0 <= p.backoff(attempt) <= cap


def test_retries_then_succeeds_and_honours_retry_after(fast_retry, sleeps):
    fn = Flaky([Failure("retry", "slow down", 429, 2.0), Failure("retry", "oops", 500)])
    assert call_with_retry(fn, fast_retry, classify) == "ok"
    assert fn.calls == 3
    assert sleeps.waits[0] == 2.0
    assert 0.0 <= sleeps.waits[1] <= 1.0  # second attempt: full jitter in [0, 2*0.5]


def test_max_attempts(fast_retry, sleeps):
    fn = Flaky([Failure("retry", "down", 503)] * 10)
    with pytest.raises(VLMError, match="after 4 attempts"):
        call_with_retry(fn, fast_retry, classify)
    assert fn.calls == 4 and len(sleeps.waits) == 3


def test_total_time_budget(sleeps):
    p = RetryPolicy(max_attempts=100, max_total_s=10.0, sleep=sleeps)
    fn = Flaky([Failure("retry", "busy", 429, 4.0)] * 100)
    with pytest.raises(VLMError, match="retry budget"):
        call_with_retry(fn, p, classify)
    assert sum(sleeps.waits) <= 10.0 and fn.calls == 3


def test_auth_fails_at_once_without_secret(fast_retry, sleeps):
    fn = Flaky([Failure("auth", "Incorrect API key provided: sk-test-SECRET123", 401)])
    with pytest.raises(AuthenticationError) as ei:
        call_with_retry(fn, fast_retry, classify, auth_hint="Check OPENAI_API_KEY.",
                        secrets=["sk-test-SECRET123"])
    assert fn.calls == 1 and sleeps.waits == []
    assert "SECRET123" not in str(ei.value) and "OPENAI_API_KEY" in str(ei.value)


def test_fatal_and_unknown_errors(fast_retry):
    with pytest.raises(VLMError, match="HTTP 400"):
        call_with_retry(Flaky([Failure("fatal", "bad request", 400)]), fast_retry, classify)

    def bug() -> None:
        raise KeyError("a bug, not a network error")

    with pytest.raises(KeyError):
        call_with_retry(bug, fast_retry, classify)


def test_httpx_classifier():
    req = httpx.Request("POST", "http://x/act")
    assert classify_httpx_exception(httpx.ConnectError("refused", request=req)).kind == "retry"
    assert classify_httpx_exception(httpx.ReadTimeout("slow", request=req)).kind == "retry"
    resp = httpx.Response(429, headers={"Retry-After": "5"}, request=req)
    f = classify_httpx_exception(httpx.HTTPStatusError("x", request=req, response=resp))
    assert f.kind == "retry" and f.retry_after_s == 5.0
    assert classify_httpx_exception(ValueError()) is None


def test_scrub():
    assert scrub("key sk-abc123 leaked", ["sk-abc123", None, ""]) == "key *** leaked"


class FakeClock:
    """Time that moves only when a request "hangs" or the policy sleeps."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now

    def sleep(self, s: float) -> None:
        self.now += s


def test_each_attempt_timeout_is_capped_by_the_budget():
    """A server that never answers: 120 s timeouts, a 300 s budget -> at most 300 s in all."""
    clock = FakeClock()
    p = RetryPolicy(max_attempts=6, max_total_s=300.0, base_delay_s=1.0, sleep=clock.sleep,
                    clock=clock, rng=random.Random(0))
    timeouts: list[float] = []

    def hang(timeout: float) -> str:
        timeouts.append(timeout)
        clock.now += timeout  # the request runs until its timeout
        raise _Boom(Failure("retry", "request timed out"))

    stats: dict = {}
    with pytest.raises(VLMError, match="retry budget"):
        call_with_retry(hang, p, classify, timeout_s=120.0, stats=stats)
    assert clock.now <= 300.0 + 1e-9
    assert timeouts[:2] == [120.0, 120.0] and 0 < timeouts[-1] < 120.0
    assert len(timeouts) == 3 and stats["attempts"] == 3
    assert stats["errors"] == ["request timed out"] * 3 and stats["waited_s"] > 0


def test_no_attempt_once_the_budget_is_spent():
    clock = FakeClock()
    p = RetryPolicy(max_attempts=10, max_total_s=5.0, base_delay_s=0.0, sleep=clock.sleep,
                    clock=clock)
    calls: list[float] = []

    def hang(timeout: float) -> str:
        calls.append(timeout)
        clock.now += timeout
        raise _Boom(Failure("retry", "request timed out"))

    with pytest.raises(VLMError, match="budget"):
        call_with_retry(hang, p, classify, timeout_s=2.0)
    assert calls == [2.0, 2.0, 1.0] and clock.now == 5.0


def test_stats_count_a_429_then_200(fast_retry, sleeps):
    stats: dict = {}
    fn = Flaky([Failure("retry", "HTTP 429: slow down", 429, 1.5)])
    assert call_with_retry(fn, fast_retry, classify, stats=stats) == "ok"
    assert stats == {"attempts": 2, "waited_s": 1.5, "errors": ["HTTP 429: slow down"]}
