"""How a model is reached, in one validated type: :class:`ModelOptions`.

``recovlm run`` (motion tasks, the robot path and the task-level suites) and ``recovlm
bench`` take the same model flags (``--vlm``, ``--base-url``, ``--cache``, ``--cache-mode``,
``--timeout``, ``--image-max-side``, ``--retry-budget``). They are checked here, once, before
any client or simulator is built, so a bad value is one line naming its flag, and every
consumer (the policy factory, the task-level recoverer and judge, the sweep's cells) builds
its client from the same object instead of re-reading loose keywords.

The retry budget is :attr:`recovlm.vlm.retry.RetryPolicy.max_total_s`: the seconds a call
may spend retrying transient failures (waits and, with a timeout, requests included) before
it gives up as an outage. None keeps the policy's default (300 s, or
``RECOVLM_RETRY_BUDGET_S``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

from pydantic import BaseModel, ConfigDict, ValidationError, field_validator, model_validator

from .cache import CACHE_MODES, ResponseCache
from .retry import RetryPolicy
from .urls import check_url

__all__ = ["ModelOptions", "MODEL_OPTION_KEYS"]

#: the keyword names of the model options where callers pass them loose (``make_policy``,
#: a sweep group's ``options``): ``vlm`` is the spec, the others are the fields' names
MODEL_OPTION_KEYS = ("vlm", "base_url", "cache", "cache_mode", "timeout", "image_max_side",
                     "retry_budget")
_FLAGS = {"spec": "--vlm", "base_url": "--base-url", "cache": "--cache",
          "cache_mode": "--cache-mode", "timeout": "--timeout",
          "image_max_side": "--image-max-side", "retry_budget": "--retry-budget"}


class ModelOptions(BaseModel):
    """The model and its transport. Every field may be None: "not given", the backend's or
    the caller's default applies. ``cache`` is a file path, or a ready cache object (an open
    :class:`ResponseCache`, or a sweep's cluster cache) that is used as it is."""

    model_config = ConfigDict(frozen=True, extra="forbid", arbitrary_types_allowed=True)

    spec: str | None = None  # BACKEND:MODEL, e.g. openai:gpt-4o
    base_url: str | None = None
    cache: Any = None
    cache_mode: str | None = None  # use (default) | refresh | replay | off
    timeout: float | None = None  # seconds per request
    image_max_side: int | None = None  # pixels; 0 keeps the size
    retry_budget: float | None = None  # seconds of retrying per call (RetryPolicy.max_total_s)

    @classmethod
    def build(cls, **fields: Any) -> "ModelOptions":
        """Like the constructor, but a bad value is a one-line ``ValueError`` naming its flag
        and an unknown field a ``TypeError`` naming the closest (pydantic's report is several
        lines meant for programmers)."""
        try:
            return cls(**fields)
        except ValidationError as err:
            first = err.errors()[0]
            name = str(first["loc"][0]) if first["loc"] else ""
            if first["type"] == "extra_forbidden":  # a misspelt field: name the close ones
                from recovlm.registry import unknown_message

                raise TypeError(unknown_message("model option", name,
                                                list(cls.model_fields))) from None
            message = str(first["msg"]).removeprefix("Value error, ")
            if message.startswith("--"):
                raise ValueError(message) from None
            flag = _FLAGS.get(name, name)
            raise ValueError(f"{flag}: {message} (got {first.get('input')!r})") from None

    @classmethod
    def split(cls, options: Mapping[str, Any]) -> tuple["ModelOptions", dict[str, Any]]:
        """The model options among loose keywords (:data:`MODEL_OPTION_KEYS`), checked, and
        the keywords that remain."""
        model = {("spec" if k == "vlm" else k): v for k, v in options.items()
                 if k in MODEL_OPTION_KEYS}
        rest = {k: v for k, v in options.items() if k not in MODEL_OPTION_KEYS}
        return cls.build(**model), rest

    # -- checks --------------------------------------------------------------------------
    @field_validator("spec")
    @classmethod
    def _spec(cls, v: str | None) -> str | None:
        if v is not None:
            from .factory import parse_spec

            parse_spec(v)  # a clear ValueError naming the known backends
        return v

    @field_validator("base_url")
    @classmethod
    def _url(cls, v: str | None) -> str | None:
        return None if v is None else check_url(v, "--base-url")

    @field_validator("cache")
    @classmethod
    def _cache(cls, v: Any) -> Any:
        return str(v) if isinstance(v, Path) else v

    @field_validator("cache_mode")
    @classmethod
    def _mode(cls, v: str | None) -> str | None:
        if v is not None and v not in CACHE_MODES:
            raise ValueError(f"--cache-mode must be one of {', '.join(CACHE_MODES)}; got {v!r}")
        return v

    @field_validator("timeout", "retry_budget")
    @classmethod
    def _seconds(cls, v: float | None, info: Any) -> float | None:
        if v is not None and not v > 0:
            raise ValueError(f"{_FLAGS[info.field_name]} must be a positive number of seconds, "
                             f"not {v!r}")
        return v

    @field_validator("image_max_side")
    @classmethod
    def _side(cls, v: int | None) -> int | None:
        if v is not None and v < 0:
            raise ValueError(f"--image-max-side must be 0 (keep the size) or more pixels, not {v}")
        return v

    @model_validator(mode="after")
    def _mode_needs_cache(self) -> "ModelOptions":
        if self.cache_mode in ("refresh", "replay") and not self.cache:
            raise ValueError(f"--cache-mode {self.cache_mode} needs --cache PATH")
        return self

    # -- what consumers build from them --------------------------------------------------
    def endpoint_meta(self) -> dict[str, str]:
        """``{"endpoint": URL}`` when the model answers at a server other than its official
        API (a model is its name and its endpoint: :func:`recovlm.vlm.urls.endpoint_of`),
        else nothing; for a run's meta and identity."""
        from recovlm.vlm.urls import endpoint_of

        endpoint = endpoint_of(self.spec, self.base_url)
        return {"endpoint": endpoint} if endpoint else {}

    def with_spec(self, spec: str | None) -> "ModelOptions":
        """The same transport for another model (a judge, a sweep cell's model)."""
        return ModelOptions.build(**{**self.model_dump(), "spec": spec})

    def store(self) -> Any:
        """The response cache to use: the ready one given, one opened on the path, or None."""
        if self.cache is None or self.cache == "":
            return None
        if isinstance(self.cache, str):
            return ResponseCache(self.cache, self.cache_mode or "use")  # type: ignore[arg-type]
        return self.cache

    def retry_policy(self) -> RetryPolicy | None:
        """The retry policy with this budget; None keeps the backend's default."""
        return None if self.retry_budget is None else RetryPolicy(max_total_s=self.retry_budget)

    def backend_options(self, image_detail: str = "default") -> dict[str, Any]:
        """The model options as a backend constructor's keywords (``image``, ``timeout``,
        ``retry``, ``image_detail``; only those given): each backend's constructor drops the
        ones that do not apply to it (a timeout to a local model, :mod:`recovlm.vlm.factory`)."""
        options: dict[str, Any] = {}
        if self.image_max_side is not None:
            from .images import ImageEncoding

            options["image"] = ImageEncoding(max_side=int(self.image_max_side) or None)
        if self.timeout is not None:
            options["timeout"] = float(self.timeout)
        if self.retry_budget is not None:
            options["retry"] = self.retry_policy()
        if image_detail != "default":
            options["image_detail"] = image_detail
        return options

    def client(self, store: Any = None, image_detail: str = "default") -> Any:
        """A ready client for :attr:`spec` (``store``: a cache already opened, else
        :meth:`store`; ``image_detail``: a strategy's model knob, for the backends that
        take one)."""
        from .factory import make_client

        if not self.spec:
            raise ValueError("no model: pass --vlm BACKEND:MODEL, e.g. openai:gpt-4o")
        options = self.backend_options(image_detail)
        return make_client(self.spec, base_url=self.base_url,
                           cache=self.store() if store is None else store, **options)
