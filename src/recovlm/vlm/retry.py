"""One retry policy for every network call (VLM APIs, the OpenVLA server).

Benchmarks send thousands of requests; rate limits and flaky servers are normal, so
transient failures (429, 5xx, connection errors, timeouts, and an HTTP 200 whose body is not
an answer at all: a proxy's HTML page, a body that does not parse, no choices) are retried
with exponential backoff and full jitter, honouring the server's ``Retry-After``. Only a
completion that parses but whose content fails the schema is the model's answer (a parse
failure, handled by :func:`recovlm.vlm.parsing.complete_structured`); everything else that
fails is an outage, and the caller stops rather than record it as a result. Credentials problems are
not transient: they fail at once, so a run does not spend minutes retrying a wrong key.
The SDKs' own retries are switched off so that this policy is the only one, and so that
tests can inject the sleep function and run instantly.
"""

from __future__ import annotations

import email.utils
import os
import random
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Literal, Mapping, TypeVar

import httpx

from .base import AuthenticationError, VLMError

__all__ = ["RetryPolicy", "Failure", "call_with_retry", "parse_retry_after",
           "classify_status", "classify_httpx_exception", "scrub", "BadReplyError",
           "DeadlineExceeded", "with_deadline", "parse_reply", "token_count", "reply_text"]

T = TypeVar("T")

RETRY_STATUSES = frozenset({408, 409, 429}) | frozenset(range(500, 600))
AUTH_STATUSES = frozenset({401, 403})


class BadReplyError(Exception):
    """An HTTP 200 whose body is not a completion: the server did not answer (retried)."""


def parse_reply(raw: Any, expected: type, what: str) -> Any:
    """The SDK's parsed object of a raw 200 reply, or :class:`BadReplyError` when the body
    does not parse into ``expected`` (a gateway's HTML page, a truncated body): an outage,
    retried like a 5xx, never an empty answer. ``what`` names it in the error."""
    ctype = raw.headers.get("content-type", "?")
    try:
        parsed = raw.parse()
    except Exception as err:  # noqa: BLE001 - the SDK's JSON or model errors
        raise BadReplyError(f"HTTP {raw.status_code} reply ({ctype}) is not {what}: "
                            f"{type(err).__name__}: {str(err)[:120]}") from None
    if not isinstance(parsed, expected):
        raise BadReplyError(f"HTTP {raw.status_code} reply ({ctype}) is not {what}: "
                            f"{str(parsed)[:120]!r}")
    return parsed


#: the largest token count a reply may report (a larger one is not a count, it is garbage)
MAX_TOKEN_COUNT = 10**9


def token_count(value: Any, field: str, status: int) -> int:
    """A reply's usage count as an int, or :class:`BadReplyError` where it is not a
    non-negative integer ("many", 1e999, -1e9, true): such a reply is not a usable completion,
    and its numbers must never reach a summary. A missing count is 0 (many local servers
    send no usage)."""
    if value is None:
        return 0
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_TOKEN_COUNT:
        raise BadReplyError(f"HTTP {status} reply's {field} is {str(value)[:40]!r}, not a "
                            "count of tokens")
    return value


def reply_text(value: Any, field: str, status: int, optional: bool = True) -> str | None:
    """A reply's text field (content, model name) as a string, or :class:`BadReplyError`
    where it is a number, a list or an object."""
    if value is None and optional:
        return None
    if not isinstance(value, str):
        raise BadReplyError(f"HTTP {status} reply's {field} is {type(value).__name__} "
                            f"{str(value)[:40]!r}, not text")
    return value


class DeadlineExceeded(Exception):
    """A reply that did not arrive in full within the per-request timeout (a slow trickle
    resets a socket's read timeout with every byte; this bounds the whole reply)."""


def with_deadline(fn: Callable[[], T], seconds: float) -> T:
    """``fn()``, or :class:`DeadlineExceeded` after ``seconds`` of wall-clock time.

    ``fn`` runs in a daemon thread; when the deadline passes it is abandoned (its socket is
    closed by its own timeouts or at exit) and the caller moves on to the next attempt."""
    box: dict[str, Any] = {}
    done = threading.Event()

    def target() -> None:
        try:
            box["value"] = fn()
        except BaseException as err:  # noqa: BLE001 - re-raised in the caller's thread
            box["error"] = err
        finally:
            done.set()

    threading.Thread(target=target, daemon=True, name="recovlm-request").start()
    if not done.wait(max(0.001, float(seconds))):
        raise DeadlineExceeded(f"timed out: no complete reply within {seconds:g} s")
    if "error" in box:
        raise box["error"]
    return box["value"]


def _env_number(name: str, default: float, cast: Callable[[str], Any] = float) -> Any:
    """A retry knob from the environment (``RECOVLM_RETRY_ATTEMPTS``, ``RECOVLM_RETRY_BASE_S``,
    ``RECOVLM_RETRY_BUDGET_S``), e.g. to fail fast against a local server; a bad value is
    ignored."""
    raw = os.environ.get(name)
    try:
        value = cast(raw) if raw is not None else None
    except ValueError:
        value = None
    return value if value is not None and value > 0 else cast(default)


@dataclass
class RetryPolicy:
    """Bounded by ``max_attempts`` and by ``max_total_s``: waiting and, when the caller passes
    its per-request timeout to :func:`call_with_retry`, time spent in requests included.
    The defaults (6 attempts, 1 s base delay, 300 s budget) can be changed with the
    environment variables ``RECOVLM_RETRY_ATTEMPTS``, ``RECOVLM_RETRY_BASE_S`` and
    ``RECOVLM_RETRY_BUDGET_S``."""

    max_attempts: int = field(default_factory=lambda: _env_number("RECOVLM_RETRY_ATTEMPTS", 6, int))
    max_total_s: float = field(default_factory=lambda: _env_number("RECOVLM_RETRY_BUDGET_S", 300.0))
    base_delay_s: float = field(default_factory=lambda: _env_number("RECOVLM_RETRY_BASE_S", 1.0))
    max_delay_s: float = 60.0
    sleep: Callable[[float], None] = time.sleep
    clock: Callable[[], float] = time.monotonic
    rng: random.Random = field(default_factory=random.Random)

    def backoff(self, attempt: int) -> float:
        """Full jitter: uniform in [0, min(cap, base * 2**(attempt-1))]."""
        return self.rng.uniform(0.0, min(self.max_delay_s,
                                         self.base_delay_s * 2.0 ** (attempt - 1)))


@dataclass(frozen=True)
class Failure:
    """What a failed call means for retrying."""

    kind: Literal["retry", "auth", "fatal"]
    message: str
    status: int | None = None
    retry_after_s: float | None = None


Classifier = Callable[[BaseException], "Failure | None"]


def parse_retry_after(headers: Mapping[str, str] | None, now: float | None = None
                      ) -> float | None:
    """Seconds to wait from ``retry-after-ms``, ``Retry-After`` (seconds or HTTP date)."""
    if not headers:
        return None
    lower = {k.lower(): v for k, v in headers.items()}
    ms = lower.get("retry-after-ms")
    if ms is not None:
        try:
            return max(0.0, float(ms) / 1000.0)
        except ValueError:
            pass
    value = lower.get("retry-after")
    if value is None:
        return None
    value = value.strip()
    try:
        return max(0.0, float(value))
    except ValueError:
        pass
    try:
        when = email.utils.parsedate_to_datetime(value)
    except (TypeError, ValueError):
        return None
    if when is None:
        return None
    now = time.time() if now is None else now
    return max(0.0, when.timestamp() - now)


def classify_status(status: int, headers: Mapping[str, str] | None, message: str) -> Failure:
    if status in AUTH_STATUSES:
        return Failure("auth", message, status)
    if status in RETRY_STATUSES:
        return Failure("retry", message, status, parse_retry_after(headers))
    return Failure("fatal", message, status)


def classify_httpx_exception(exc: BaseException) -> Failure | None:
    if isinstance(exc, httpx.HTTPStatusError):
        return classify_status(exc.response.status_code, exc.response.headers,
                               f"HTTP {exc.response.status_code}: {exc.response.text[:300]}")
    if isinstance(exc, httpx.TimeoutException):
        return Failure("retry", f"timed out ({type(exc).__name__})")
    if isinstance(exc, (BadReplyError, DeadlineExceeded)):
        return Failure("retry", str(exc))
    if isinstance(exc, httpx.TransportError):
        return Failure("retry", f"connection error: {exc}")
    return None


def scrub(text: str, secrets: Iterable[str | None]) -> str:
    """Remove secrets (API keys) from a message before it reaches a log or an exception."""
    for s in secrets:
        if s and len(s) >= 4:
            text = text.replace(s, "***")
    return text


def call_with_retry(fn: Callable[..., T], policy: RetryPolicy, classify: Classifier, *,
                    what: str = "request", auth_hint: str = "",
                    secrets: Iterable[str | None] = (), timeout_s: float | None = None,
                    stats: dict[str, Any] | None = None) -> T:
    """Call ``fn`` until it succeeds, a non-transient error occurs or the budget runs out.

    ``timeout_s`` is the per-request timeout. When it is given, ``fn`` is called as
    ``fn(timeout)`` with the timeout of that attempt: ``timeout_s`` capped by what is left of
    ``policy.max_total_s``, so a server that never answers costs at most the budget, not
    ``max_attempts`` full timeouts; once the budget is spent there is no further attempt.
    Without it, ``fn()`` is called and the budget is checked only between attempts.

    ``stats`` (a dict) is filled in as the call goes: ``attempts`` (requests sent),
    ``waited_s`` (backoff sleeps) and ``errors`` (what each failed attempt said), so a
    caller can log a 429-then-200.

    Exceptions the classifier does not recognise propagate unchanged (they are bugs, not
    network trouble). Raises :class:`AuthenticationError` or :class:`VLMError`.
    """
    secrets = tuple(secrets)
    stats = {} if stats is None else stats
    stats.update(attempts=0, waited_s=0.0, errors=[])
    start = policy.clock()
    waited = 0.0
    attempt = 0
    last_msg = ""
    while True:
        attempt += 1
        elapsed = max(policy.clock() - start, waited)
        left = policy.max_total_s - elapsed
        if attempt > 1 and left <= 0:
            raise VLMError(f"{what} failed after {attempt - 1} attempts ({elapsed:.1f} s): the "
                           f"{policy.max_total_s:g} s retry budget is spent; last error: "
                           f"{last_msg}")
        stats["attempts"] = attempt
        try:
            if timeout_s is None:
                return fn()
            return fn(max(0.001, min(float(timeout_s), left)) if left > 0 else float(timeout_s))
        except Exception as exc:  # noqa: BLE001 - classified below
            failure = classify(exc)
            if failure is None:
                raise
            msg = scrub(failure.message, secrets)
            last_msg = msg
            stats["errors"].append(msg[:200])
            delay = _next_wait(failure, msg, exc, attempt, max(policy.clock() - start, waited),
                               policy, what, auth_hint)
            policy.sleep(delay)
            waited += delay
            stats["waited_s"] = round(waited, 3)


def _next_wait(failure: Failure, msg: str, exc: Exception, attempt: int, elapsed: float,
               policy: RetryPolicy, what: str, auth_hint: str) -> float:
    """Seconds to wait before the next attempt after ``failure``; or the error that ends the
    call: credentials rejected, a non-transient error, the attempts or the budget spent."""
    if failure.kind == "auth":
        hint = f" {auth_hint}" if auth_hint else ""
        raise AuthenticationError(
            f"{what}: the server rejected the credentials (HTTP {failure.status})."
            f"{hint} Server said: {msg}") from None
    if failure.kind == "fatal":
        status = f"HTTP {failure.status}: " if failure.status else ""
        raise VLMError(f"{what} failed: {status}{msg}") from exc
    if attempt >= policy.max_attempts:
        raise VLMError(f"{what} failed after {attempt} attempts "
                       f"({elapsed:.1f} s): {msg}") from exc
    delay = (failure.retry_after_s if failure.retry_after_s is not None
             else policy.backoff(attempt))
    if elapsed + delay >= policy.max_total_s:
        raise VLMError(f"{what} failed after {attempt} attempts ({elapsed:.1f} s): "
                       f"the next wait ({delay:.1f} s) would exceed the "
                       f"{policy.max_total_s:g} s retry budget; last error: "
                       f"{msg}") from exc
    return delay


def sdk_error_classifier(sdk: Any) -> Callable[[BaseException], "Failure | None"]:
    """Classify errors of an official provider SDK (``openai`` or ``anthropic``).

    Both SDKs are generated from the same template and raise the same error classes, so one
    classifier serves both: HTTP status errors by status (and Retry-After), timeouts and
    connection errors retried, any other API error fatal.
    """
    def classify(exc: BaseException) -> Failure | None:
        if isinstance(exc, (BadReplyError, DeadlineExceeded)):
            return Failure("retry", str(exc))
        if isinstance(exc, sdk.APIResponseValidationError):  # a 200 that is not a completion
            return Failure("retry", f"the reply is not a completion: {exc}")
        if isinstance(exc, sdk.APIStatusError):
            return classify_status(exc.status_code, exc.response.headers, exc.message)
        if isinstance(exc, sdk.APITimeoutError):
            return Failure("retry", "request timed out")
        if isinstance(exc, sdk.APIConnectionError):
            return Failure("retry", f"connection error: {exc}")
        if isinstance(exc, sdk.APIError):  # e.g. a reply that is not a completion
            return Failure("fatal", str(exc))
        return None
    return classify
