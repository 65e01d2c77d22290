"""Server URLs (``--base-url``, ``--openvla-url``) are checked before anything is sent, so a typo
is one clear line at once instead of minutes of retried connection errors."""

from __future__ import annotations

from urllib.parse import urlparse

__all__ = ["URLError", "check_url", "endpoint_label", "endpoint_of"]


class URLError(ValueError):
    """A server URL that cannot be connected to as written."""


def check_url(url: str, option: str = "--base-url") -> str:
    """``url`` when it is an absolute http(s) URL with a host (and a valid port); else
    :class:`URLError` naming the option and the value."""
    example = "e.g. http://localhost:11434/v1"
    if not isinstance(url, str) or not url.strip():
        raise URLError(f"{option} is empty; give the server's URL ({example})")
    try:
        parts = urlparse(url.strip())
        port = parts.port  # raises on a port that is not a number in 0..65535
    except ValueError as err:
        raise URLError(f"{option} {url!r} is not a valid URL ({err}; {example})") from None
    if parts.scheme not in ("http", "https"):
        raise URLError(f"{option} {url!r} is not an http:// or https:// URL ({example})")
    if not parts.hostname:
        raise URLError(f"{option} {url!r} has no host name ({example})")
    if port == 0:
        raise URLError(f"{option} {url!r} has port 0 ({example})")
    return url


#: each API backend's official host, and the variable its SDK reads another URL from
OFFICIAL_ENDPOINTS = {"openai": ("api.openai.com", "OPENAI_BASE_URL"),
                      "anthropic": ("api.anthropic.com", "ANTHROPIC_BASE_URL")}


def endpoint_of(spec: str | None, base_url: str | None = None) -> str | None:
    """Where a model spec's requests go, when that is not the backend's official API: the URL
    as ``scheme://host:port/path`` (no credentials, query or fragment: never a key). None
    for the official endpoint and for backends that call no server (``literal:``, ``hf:``).

    A model is its name *and* its endpoint: a local server answering as ``openai:gpt-4o`` is
    not GPT-4o, so the endpoint goes into run identities, summaries, table labels and cache
    keys."""
    import os

    backend = (spec or "").partition(":")[0]
    if backend not in OFFICIAL_ENDPOINTS:
        return None
    host, env = OFFICIAL_ENDPOINTS[backend]
    url = base_url or os.environ.get(env) or None
    if not url:
        return None
    parts = urlparse(url.strip())
    if (parts.hostname or "") == host:
        return None
    port = f":{parts.port}" if parts.port else ""
    path = parts.path.rstrip("/")
    return f"{parts.scheme}://{parts.hostname}{port}{path}"


def endpoint_label(endpoint: str | None) -> str:
    """``host:port`` of an endpoint, for table labels ("gpt-4o @ localhost:8000")."""
    if not endpoint:
        return ""
    parts = urlparse(endpoint)
    return f"{parts.hostname}{f':{parts.port}' if parts.port else ''}{parts.path.rstrip('/')}"
