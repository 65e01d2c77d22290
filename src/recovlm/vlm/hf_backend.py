"""A local transformers vision-language model as a backend (``hf:PATH`` or ``hf:OWNER/NAME``).

For open models without a server, and for running on a robot's own GPU. ``hf:PATH`` loads a
folder saved with ``save_pretrained``; ``hf:OWNER/NAME`` (or ``hf:OWNER/NAME@REVISION``) is a
Hugging Face Hub id, fetched once with ``huggingface_hub.snapshot_download`` into the Hub's
cache (``HF_HOME``; ``HF_HUB_OFFLINE=1`` uses the cache only) and loaded from there. Either way
the Auto classes then load the folder with ``local_files_only``, and the snapshot's commit is
part of the backend's settings (so cached answers of another revision are not replayed).
Decoding is greedy so repeated runs give the same answers. Images go through the same
encoding as for the API backends (downscale, JPEG), so that a local and a served copy of a
model see the same pixels.
"""

from __future__ import annotations

import io
import threading
import time
import re
from pathlib import Path
from typing import Any

from PIL import Image
from pydantic import BaseModel

from ._backend import BaseBackend, EncodedMessage
from .base import Usage, VLMResponse
from .images import EncodedImage, ImageEncoding
from .retry import RetryPolicy
from .factory import BACKENDS, drop_options

__all__ = ["HFClient"]

INSTALL_HINT = ("the hf backend needs torch and transformers: pip install 'recovlm[hf]'")
# Sampling knobs that make no sense under greedy decoding; accepted and ignored so that the
# same call works for every backend.
_IGNORED = frozenset({"temperature", "top_p", "top_k", "seed"})


def _import_hf() -> tuple[Any, Any]:
    try:
        import torch
        import transformers
    except ImportError as e:
        raise ImportError(INSTALL_HINT) from e
    return torch, transformers


class HFClient(BaseBackend):
    """A model folder saved with ``save_pretrained`` (weights, config, processor)."""

    backend = "hf"

    def __init__(self, path: str | Path, *, device: str | None = None,
                 dtype: str | None = None, max_new_tokens: int = 512,
                 image: ImageEncoding | None = None, retry: RetryPolicy | None = None,
                 default_params: dict[str, Any] | None = None) -> None:
        folder, self.revision = resolve_model(str(path))
        defaults = dict(default_params or {})
        defaults.setdefault("max_new_tokens", max_new_tokens)
        super().__init__(str(path), image=image, retry=retry, default_params=defaults)
        torch, transformers = _import_hf()
        self._torch = torch
        self.folder = folder
        self.device = device or ("cuda" if torch.cuda.is_available() else "cpu")
        kwargs: dict[str, Any] = {"local_files_only": True}
        if dtype is not None:
            key = "dtype" if int(transformers.__version__.split(".")[0]) >= 5 else "torch_dtype"
            kwargs[key] = dtype if dtype == "auto" else getattr(torch, dtype)
        try:
            self.processor = transformers.AutoProcessor.from_pretrained(folder,
                                                                        local_files_only=True)
            self.hf_model = transformers.AutoModelForImageTextToText.from_pretrained(
                folder, **kwargs).to(self.device).eval()
        except (OSError, ValueError, KeyError) as err:  # not a model folder it can load
            raise ValueError(f"hf backend: {folder} is not a model transformers can load "
                             f"({type(err).__name__}: {str(err).splitlines()[0][:160]})") from None
        if getattr(self.processor, "chat_template", None) is None:
            raise ValueError(f"hf backend: {folder} has no chat template in its processor "
                             f"(chat_template.json or chat_template.jinja)")
        self._lock = threading.Lock()
        self._fingerprint = sorted((p.name, p.stat().st_size) for p in folder.iterdir()
                                   if p.suffix in (".safetensors", ".bin", ".json"))

    def __repr__(self) -> str:
        return f"HFClient(path={str(self.folder)!r}, device={self.device!r})"

    def settings(self) -> dict[str, Any]:
        return {"files": self._fingerprint, "decoding": "greedy",
                **({"revision": self.revision} if self.revision else {})}

    def to_conversation(self, prepared: list[EncodedMessage]
                        ) -> tuple[list[dict[str, Any]], list[Image.Image]]:
        conv: list[dict[str, Any]] = []
        images: list[Image.Image] = []
        for m in prepared:
            content: list[dict[str, Any]] = []
            for p in m.parts:
                if isinstance(p, EncodedImage):
                    images.append(Image.open(io.BytesIO(p.data)).convert("RGB"))
                    content.append({"type": "image"})
                else:
                    content.append({"type": "text", "text": p})
            conv.append({"role": m.role, "content": content})
        return conv, images

    def _send(self, prepared: list[EncodedMessage], schema: type[BaseModel] | None,
              params: dict[str, Any]) -> VLMResponse:
        gen = {k: v for k, v in params.items() if k not in _IGNORED}
        if "max_tokens" in gen:  # the API backends' name for the same limit
            gen["max_new_tokens"] = gen.pop("max_tokens")
        conv, images = self.to_conversation(prepared)
        prompt = self.processor.apply_chat_template(conv, add_generation_prompt=True,
                                                    tokenize=False)
        inputs = self.processor(text=prompt, images=images or None, return_tensors="pt")
        inputs = inputs.to(self.device)
        n_in = int(inputs["input_ids"].shape[1])
        t0 = time.perf_counter()
        with self._lock, self._torch.inference_mode():
            out = self.hf_model.generate(**inputs, do_sample=False, **gen)
        latency = time.perf_counter() - t0
        new = out[0, n_in:]
        text = self.processor.decode(new, skip_special_tokens=True).strip()
        request_bytes = sum(len(p.data) if isinstance(p, EncodedImage) else len(p.encode())
                            for m in prepared for p in m.parts)
        return VLMResponse(text=text, usage=Usage(n_in, int(new.shape[0])), latency_s=latency,
                           request_bytes=request_bytes, cost_usd=None, model=self.model,
                           extra={"device": self.device})


#: a Hub id: OWNER/NAME, optionally @REVISION (a branch, tag or commit)
HUB_ID = re.compile(r"^(?P<repo>[A-Za-z0-9][\w.-]*/[\w.-]+)(?:@(?P<rev>[\w./-]+))?$")


def resolve_model(spec: str) -> tuple[Path, str | None]:
    """The local folder of ``hf:SPEC`` and, for a Hub id, the commit it resolved to. A folder
    that exists wins; anything else that looks like ``OWNER/NAME[@REVISION]`` is fetched from
    the Hub (or found in its cache). A bad path or an id that cannot be had is one line."""
    folder = Path(spec).expanduser()
    if folder.is_dir():
        return folder, None
    hub = HUB_ID.match(spec)
    if hub is None or spec.startswith((".", "/", "~")):
        raise ValueError(f"hf backend: model folder not found: {folder} (hf:PATH takes a "
                         "local folder a model was saved into with save_pretrained, or a "
                         "Hugging Face Hub id OWNER/NAME)")
    try:
        from huggingface_hub import snapshot_download
        from huggingface_hub.errors import HfHubHTTPError, LocalEntryNotFoundError
    except ImportError as e:
        raise ImportError("a Hub id needs huggingface_hub: pip install 'recovlm[hf]'") from e
    repo, rev = hub["repo"], hub["rev"]
    try:
        local = Path(snapshot_download(repo, revision=rev))
    except LocalEntryNotFoundError as err:  # offline, or the Hub unreachable, and not cached
        raise ValueError(f"hf backend: {repo}{'@' + rev if rev else ''} is not in the Hub's "
                         f"local cache and the Hub cannot be reached "
                         f"({str(err).splitlines()[0][:160]}); download it where the Hub is "
                         "reachable (huggingface-cli download REPO), or give its folder") from None
    except (HfHubHTTPError, OSError, ValueError) as err:
        raise ValueError(f"hf backend: cannot get {repo} from the Hugging Face Hub "
                         f"({type(err).__name__}: {str(err).splitlines()[0][:160]})") from None
    return local, local.name


@BACKENDS.register("hf")
def build(model: str, base_url: str | None, options: dict[str, Any]) -> HFClient:
    """``hf:/path/to/folder``: a local model, so no server, timeout or retry budget."""
    if base_url is not None:
        raise ValueError("--base-url does not apply to the hf backend (a local folder); "
                         "for a served model use openai:MODEL with --base-url")
    return HFClient(model, **drop_options(options, "timeout", "retry", "image_detail"))
