"""Server URLs (``--base-url``, ``--openvla-url``) are checked before anything is sent, so a typo
is one clear line at once instead of minutes of retried connection errors."""

from __future__ import annotations

from urllib.parse import urlparse

__all__ = ["URLError", "check_url"]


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
