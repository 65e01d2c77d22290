"""VLM clients: one protocol (:mod:`.base`), backends for OpenAI-compatible servers,
Anthropic and local transformers models, plus retries, parsing and a response cache.

Backends that need optional packages (anthropic, torch) are imported only when used.
"""

from .base import (AuthenticationError, ImagePart, Message, ParseError, Usage, VLMClient,
                   VLMError, VLMResponse)
from .cache import CACHE_MODES, CacheMissError, CachedClient, ResponseCache
from .factory import BACKENDS, make_client, parse_spec
from .images import ImageEncoding, encode_image
from .parsing import complete_structured, parse_answer
from .retry import RetryPolicy
from .scripted import ScriptedClient
from .usage import estimate_cost

__all__ = [
    "AuthenticationError", "ImagePart", "Message", "ParseError", "Usage", "VLMClient",
    "VLMError", "VLMResponse", "CACHE_MODES", "CacheMissError", "CachedClient",
    "ResponseCache", "BACKENDS", "make_client", "parse_spec", "ImageEncoding",
    "encode_image", "complete_structured", "parse_answer", "RetryPolicy", "ScriptedClient",
    "estimate_cost",
]
