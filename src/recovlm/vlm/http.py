"""An httpx transport that caps what a reply may cost before anything decodes it.

A model server (or whatever answers at its URL) can send a 2 GB body, or a 4 MB gzip body
that inflates to 4 GB: either would take the process's memory before the SDK parsed a byte.
:class:`CappedTransport` reads the body off the wire up to :data:`MAX_REPLY_BYTES`, inflates a
``gzip`` or ``deflate`` body itself under the same cap (so httpx never inflates it again),
and refuses any other encoding. A reply over the cap is a transport error: the SDK turns it
into a connection error, retried and then an outage, never an answer.

Used by the OpenAI and Anthropic backends (through their SDKs' ``http_client``) and by the
OpenVLA client. The SDKs speak ``httpx2`` (the OpenAI and Anthropic SDKs' own fork of httpx),
the OpenVLA client ``httpx``: :func:`capped_transport` builds the transport for either.
"""

from __future__ import annotations

import functools
import zlib
from types import ModuleType
from typing import Any

import httpx

#: the largest reply body accepted, compressed or inflated (a completion is kilobytes)
MAX_REPLY_BYTES = 8 * 1024 * 1024

_GZIP = ("gzip", "x-gzip")


def capped_transport(http: ModuleType = httpx, max_bytes: int = MAX_REPLY_BYTES) -> Any:
    """A :class:`CappedTransport` for ``http`` (``httpx`` or ``httpx2``), over its default
    transport."""
    return _classes(http)[1](max_bytes=max_bytes)


def sdk_http_client(sdk: ModuleType) -> Any:
    """An SDK's default HTTP client (``openai.DefaultHttpxClient``...) over a capped
    transport of the HTTP module that SDK speaks."""
    client_cls = sdk.DefaultHttpxClient
    http = __import__(client_cls.__mro__[1].__module__.split(".")[0])
    return client_cls(transport=capped_transport(http))


@functools.lru_cache(maxsize=4)
def _classes(http: ModuleType) -> tuple[type, type]:
    class ReplyTooLargeError(http.ReadError):
        """A reply body over the cap (on the wire, or once inflated)."""

    class CappedTransport(http.BaseTransport):
        """Wraps a transport (default :class:`http.HTTPTransport`); see the module docstring."""

        def __init__(self, inner: http.BaseTransport | None = None,
                     max_bytes: int = MAX_REPLY_BYTES) -> None:
            self.inner = inner or http.HTTPTransport()
            self.max_bytes = int(max_bytes)

        def handle_request(self, request: http.Request) -> http.Response:
            # ask for what this transport can inflate under its cap, nothing else
            request.headers["Accept-Encoding"] = "gzip, deflate"
            response = self.inner.handle_request(request)
            try:
                body = self._read(response, request)
            finally:
                response.close()
            encoding = response.headers.get("content-encoding", "identity").strip().lower()
            headers = [(k, v) for k, v in response.headers.multi_items()
                       if k.lower() not in ("content-encoding", "content-length",
                                            "transfer-encoding")]
            if encoding in _GZIP or encoding == "deflate":
                body = self._inflate(body, encoding, request)
            elif encoding not in ("", "identity"):
                raise http.DecodingError(f"reply from {request.url.host} has Content-Encoding "
                                          f"{encoding!r}, which recovlm does not accept",
                                          request=request)
            headers.append(("content-length", str(len(body))))
            return http.Response(response.status_code, headers=headers, content=body,
                                  request=request, extensions=response.extensions)

        def _read(self, response: http.Response, request: http.Request) -> bytes:
            return _read_capped(response, self.max_bytes, self._too_large(request))

        def _inflate(self, body: bytes, encoding: str, request: http.Request) -> bytes:
            def undecodable(why: str) -> Exception:
                return http.DecodingError(f"reply from {request.url.host} does not inflate "
                                          f"({encoding}): {why}", request=request)

            return _inflate_capped(body, encoding, self.max_bytes, self._too_large(request),
                                   undecodable)

        def _too_large(self, request: http.Request) -> Any:
            """The error for a reply over the cap, given how it was found to be."""
            return lambda how: ReplyTooLargeError(
                f"reply from {request.url.host} is over recovlm's {self.max_bytes} byte cap "
                f"({how}): not read further", request=request)

        def close(self) -> None:
            self.inner.close()
    return ReplyTooLargeError, CappedTransport


def _read_capped(response: Any, max_bytes: int, too_large: Any) -> bytes:
    """A response's raw body, at most ``max_bytes`` (a declared length past it is refused
    before reading); ``too_large(how)`` is the error to raise."""
    declared = response.headers.get("content-length", "")
    if declared.isdigit() and int(declared) > max_bytes:
        raise too_large(f"says {declared} bytes")
    chunks, size = [], 0
    for chunk in response.stream:
        size += len(chunk)
        if size > max_bytes:
            raise too_large("kept coming")
        chunks.append(chunk)
    return b"".join(chunks)


def _inflate_capped(body: bytes, encoding: str, max_bytes: int, too_large: Any,
                    undecodable: Any) -> bytes:
    """A gzip or deflate body inflated to at most ``max_bytes`` (raw deflate too, which some
    servers send as "deflate")."""
    wbits = 16 + zlib.MAX_WBITS if encoding in _GZIP else zlib.MAX_WBITS
    try:
        inflater = zlib.decompressobj(wbits)
        out = inflater.decompress(body, max_bytes + 1)
    except zlib.error:
        try:
            inflater = zlib.decompressobj(-zlib.MAX_WBITS)
            out = inflater.decompress(body, max_bytes + 1)
        except zlib.error as err:
            raise undecodable(str(err)) from None
    if len(out) > max_bytes or inflater.unconsumed_tail:
        raise too_large(f"inflates ({encoding}) past it")
    return out
