"""A response cache, so experiments can be re-run and reports rebuilt without paying twice.

Modes: ``use`` (answer from the cache, call and store on a miss), ``refresh`` (always call,
overwrite), ``replay`` (never call: a miss is an error, which proves a run is reproducible
from recorded answers), ``off``. One SQLite file holds it (stdlib, WAL mode), so several
threads and processes of a benchmark can share it. The key is a SHA-256 over the backend,
model, generation parameters, backend settings, the messages with the *encoded* image bytes
and the schema; only the response (text, usage, latency, cost) and a description of the
request (prompts, image hashes) are stored: never keys or headers.

The file is checked when it is opened (SQLite's ``quick_check``, the ``responses`` table, the
schema version in ``PRAGMA user_version``), and every entry is checked when it is read. A
problem is a :class:`CacheError`, a :class:`VLMError`: it stops the run with one line, like an
outage, and is never taken for the model's answer or for a policy error.
"""

from __future__ import annotations

import hashlib
import json
import sqlite3
import threading
import time
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel

from ._backend import BaseBackend, finish_response
from .base import ImagePart, Message, ParseError, Usage, VLMError, VLMResponse, VLMClient

__all__ = ["CacheMode", "CACHE_MODES", "CacheMissError", "CacheError", "ResponseCache",
           "CachedClient", "request_key", "CACHE_SCHEMA"]

#: ``PRAGMA user_version`` of a cache file this recovlm writes (0: a file from before the
#: version was recorded, same layout)
CACHE_SCHEMA = 1

CacheMode = Literal["use", "refresh", "replay", "off"]
CACHE_MODES: tuple[str, ...] = ("use", "refresh", "replay", "off")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS responses (
    key TEXT PRIMARY KEY,
    backend TEXT NOT NULL,
    model TEXT NOT NULL,
    created_at REAL NOT NULL,
    request TEXT NOT NULL,
    response TEXT NOT NULL
)"""


class CacheMissError(VLMError):
    """Replay mode found no recorded answer for a request."""


class CacheError(VLMError):
    """The cache file cannot be used (not a database, damaged, another schema)."""


_RECORD_FIELDS = {"text": str, "input_tokens": int, "output_tokens": int}


def _canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=False,
                      default=str)


def request_key(material: dict[str, Any]) -> str:
    return hashlib.sha256(_canonical(material).encode("utf-8")).hexdigest()


def _response_to_record(resp: VLMResponse) -> dict[str, Any]:
    extra = json.loads(_canonical(resp.extra)) if resp.extra else {}
    return {"text": resp.text, "input_tokens": resp.usage.input_tokens,
            "output_tokens": resp.usage.output_tokens, "latency_s": resp.latency_s,
            "request_bytes": resp.request_bytes, "cost_usd": resp.cost_usd,
            "model": resp.model, "extra": extra}


def _record_to_response(rec: dict[str, Any]) -> VLMResponse:
    return VLMResponse(text=rec["text"], usage=Usage(rec["input_tokens"], rec["output_tokens"]),
                       latency_s=rec["latency_s"], request_bytes=rec["request_bytes"],
                       cost_usd=rec["cost_usd"], cached=True, model=rec["model"],
                       extra=dict(rec.get("extra") or {}))


class ResponseCache:
    """SQLite-backed store of responses; see the module docstring for the modes."""

    def __init__(self, path: str | Path, mode: CacheMode = "use", *,
                 timeout_s: float = 60.0) -> None:
        if mode not in CACHE_MODES:
            raise ValueError(f"cache mode must be one of {', '.join(CACHE_MODES)}; "
                             f"got {mode!r}")
        self.path = Path(path)
        self.mode: CacheMode = mode
        self.timeout_s = timeout_s
        self._local = threading.local()
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0
        self.writes = 0
        if mode != "off":
            if self.path.is_dir():
                raise CacheError(f"cache {self.path} is a directory; give a file path, e.g. "
                                 f"{self.path / 'cache.sqlite'}")
            try:
                self.path.parent.mkdir(parents=True, exist_ok=True)
            except OSError as err:
                raise CacheError(f"cannot create the folder of cache {self.path}: "
                                 f"{err.strerror or err}") from None
            self._check(self._conn())  # create or check the file now: fail early, one line

    def _fail(self, err: BaseException, doing: str) -> CacheError:
        return CacheError(f"cache {self.path} cannot be {doing}: {err} (is it a recovlm "
                          "response cache? delete it, or pass another --cache)")

    def _conn(self) -> sqlite3.Connection:
        conn = getattr(self._local, "conn", None)
        if conn is None:
            try:
                conn = sqlite3.connect(self.path, timeout=self.timeout_s, isolation_level=None)
                conn.execute(f"PRAGMA busy_timeout = {int(self.timeout_s * 1000)}")
                conn.execute("PRAGMA journal_mode = WAL")
                conn.execute("PRAGMA synchronous = NORMAL")
                conn.execute(_SCHEMA)
            except sqlite3.Error as err:
                raise self._fail(err, "opened") from None
            self._local.conn = conn
        return conn

    def _check(self, conn: sqlite3.Connection) -> None:
        """The file's integrity, table layout and schema version, once, when opened."""
        try:
            problems = [r[0] for r in conn.execute("PRAGMA quick_check").fetchall()]
            if problems != ["ok"]:
                raise CacheError(f"cache {self.path} is damaged (SQLite quick_check: "
                                 f"{'; '.join(map(str, problems[:3]))}); delete it, or pass "
                                 "another --cache")
            cols = {r[1] for r in conn.execute("PRAGMA table_info(responses)").fetchall()}
            need = {"key", "backend", "model", "created_at", "request", "response"}
            if not need <= cols:
                raise CacheError(f"cache {self.path} has a 'responses' table without the "
                                 f"columns {sorted(need - cols)}: it is not a recovlm response "
                                 "cache; pass another --cache")
            version = conn.execute("PRAGMA user_version").fetchone()[0]
            if version > CACHE_SCHEMA:
                raise CacheError(f"cache {self.path} has schema version {version}; this "
                                 f"recovlm reads version {CACHE_SCHEMA} (a newer recovlm wrote "
                                 "it): upgrade recovlm or pass another --cache")
            if version < CACHE_SCHEMA:
                conn.execute(f"PRAGMA user_version = {CACHE_SCHEMA}")
        except sqlite3.Error as err:
            raise self._fail(err, "checked") from None

    def get(self, key: str) -> VLMResponse | None:
        try:
            row = self._conn().execute("SELECT response FROM responses WHERE key = ?",
                                       (key,)).fetchone()
        except sqlite3.Error as err:
            raise self._fail(err, "read") from None
        with self._lock:
            if row is None:
                self.misses += 1
            else:
                self.hits += 1
        if row is None:
            return None
        try:
            rec = json.loads(row[0])
            for name, kind in _RECORD_FIELDS.items():
                if not isinstance(rec.get(name), kind):
                    raise ValueError(f"field {name!r} is not a {kind.__name__}")
            rec["text"].encode("utf-8")  # lone surrogates: not text any JSON log can hold
            return _record_to_response(rec)
        except (TypeError, ValueError, KeyError, AttributeError, UnicodeError) as err:
            raise CacheError(f"cache {self.path}: the entry {key[:12]}... is damaged "
                             f"({type(err).__name__}: {str(err)[:120]}); delete the file or "
                             "rerun with --cache-mode refresh") from None

    def put(self, key: str, material: dict[str, Any], resp: VLMResponse) -> None:
        try:
            self._conn().execute(
                "INSERT OR REPLACE INTO responses (key, backend, model, created_at, request, "
                "response) VALUES (?, ?, ?, ?, ?, ?)",
                (key, str(material.get("backend", "")), str(material.get("model", "")),
                 time.time(), _canonical(material), _canonical(_response_to_record(resp))))
        except sqlite3.Error as err:
            raise self._fail(err, "written") from None
        with self._lock:
            self.writes += 1

    def __len__(self) -> int:
        return self._conn().execute("SELECT COUNT(*) FROM responses").fetchone()[0]

    def close(self) -> None:
        conn = getattr(self._local, "conn", None)
        if conn is not None:
            conn.close()
            self._local.conn = None


def _generic_material(client: VLMClient, messages: list[Message],
                      schema: type[BaseModel] | None, params: dict[str, Any]
                      ) -> dict[str, Any]:
    """Key material for clients that are not a BaseBackend: raw image bytes are hashed."""
    msgs = []
    for m in messages:
        parts: list[Any] = []
        for p in m.parts:
            if isinstance(p, ImagePart):
                if isinstance(p.image, (str, Path)):
                    digest = hashlib.sha256(Path(p.image).read_bytes()).hexdigest()
                    parts.append({"image_file_sha256": digest})
                else:
                    arr = p.image
                    parts.append({"image_array_sha256": hashlib.sha256(
                        arr.tobytes()).hexdigest(), "shape": list(arr.shape),
                        "dtype": str(arr.dtype)})
            else:
                parts.append(p)
        msgs.append({"role": m.role, "parts": parts})
    name = getattr(client, "name", type(client).__name__)
    backend, _, model = name.partition(":")
    return {"backend": backend, "model": model, "params": params, "messages": msgs,
            "schema": schema.model_json_schema() if schema is not None else None}


class CachedClient:
    """A VLMClient that answers from a :class:`ResponseCache` before asking ``inner``.

    A cached answer is validated again against the schema, so it behaves exactly like the
    live one (same ``parsed``, same ParseError), with ``cached=True``. Latency, usage and
    cost are those recorded when the answer was first obtained.
    """

    def __init__(self, inner: VLMClient, cache: ResponseCache) -> None:
        self.inner = inner
        self.cache = cache
        self.name = inner.name

    def __repr__(self) -> str:
        return f"CachedClient({self.inner!r}, mode={self.cache.mode!r})"

    def complete(self, messages: list[Message], schema: type[BaseModel] | None = None,
                 **params: Any) -> VLMResponse:
        if self.cache.mode == "off":
            return self.inner.complete(messages, schema, **params)
        if isinstance(self.inner, BaseBackend):
            prepared = self.inner.prepare(messages)
            material = self.inner.key_material(prepared, schema, params)

            def live() -> VLMResponse:
                return self.inner.complete_prepared(prepared, schema, **params)  # type: ignore
        else:
            material = _generic_material(self.inner, messages, schema, params)

            def live() -> VLMResponse:
                return self.inner.complete(messages, schema, **params)
        key = request_key(material)
        if self.cache.mode in ("use", "replay"):
            hit = self.cache.get(key)
            if hit is not None:
                return finish_response(hit, schema)
            if self.cache.mode == "replay":
                raise CacheMissError(
                    f"cache miss in replay mode for {material['backend']}:"
                    f"{material['model']} (key {key[:12]}...) in {self.cache.path}; "
                    f"record it first with cache mode 'use'")
        try:
            resp = live()
        except ParseError as e:
            if e.response is not None:
                e.response.extra["cache_key"] = key
                self.cache.put(key, material, e.response)
            raise
        resp.extra["cache_key"] = key
        self.cache.put(key, material, resp)
        return resp
