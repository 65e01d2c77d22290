"""Turn the images of a message into the bytes a model is sent.

Every backend goes through :func:`encode_image`, so that what a model sees (size, format,
compression) is set in one place, is part of the cache key, and is the same for API and
local models. 640x480 renders are small already; the cap exists for large photos and
reference images, which cost tokens and upload time for no gain in accuracy.
"""

from __future__ import annotations

import base64
import io
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from PIL import Image, ImageOps

__all__ = ["ImageEncoding", "EncodedImage", "encode_image", "load_image"]


@dataclass(frozen=True)
class ImageEncoding:
    """How images are prepared for a model."""

    max_side: int | None = 768  # longest side after downscaling; None keeps the size
    format: Literal["jpeg", "png"] = "jpeg"
    quality: int = 90  # JPEG quality

    def __post_init__(self) -> None:
        if self.format not in ("jpeg", "png"):
            raise ValueError(f"image format must be 'jpeg' or 'png', not {self.format!r}")
        if self.max_side is not None and self.max_side < 1:
            raise ValueError("max_side must be a positive number of pixels or None")
        if not 1 <= self.quality <= 100:
            raise ValueError("JPEG quality must be in 1..100")


@dataclass(frozen=True)
class EncodedImage:
    data: bytes
    mime: str
    width: int
    height: int

    @property
    def base64(self) -> str:
        return base64.b64encode(self.data).decode("ascii")

    @property
    def data_uri(self) -> str:
        return f"data:{self.mime};base64,{self.base64}"


def load_image(image: np.ndarray | Path | str | Image.Image) -> Image.Image:
    """An RGB PIL image from an array, a file (EXIF orientation applied) or a PIL image."""
    if isinstance(image, Image.Image):
        return image.convert("RGB") if image.mode != "RGB" else image
    if isinstance(image, (str, Path)):
        path = Path(image)
        if not path.is_file():
            raise FileNotFoundError(f"image file not found: {path}")
        with Image.open(path) as im:
            im = ImageOps.exif_transpose(im)  # phone photos store rotation in EXIF only
            return im.convert("RGB")
    if isinstance(image, np.ndarray):
        arr = image
        if arr.dtype != np.uint8:
            if np.issubdtype(arr.dtype, np.floating) and arr.size and 0.0 <= arr.min() \
                    and arr.max() <= 1.0:
                arr = (arr * 255.0 + 0.5).astype(np.uint8)
            else:
                raise ValueError(f"image array must be uint8 (or float in [0, 1]), "
                                 f"got {arr.dtype}")
        if arr.ndim == 2:
            return Image.fromarray(np.ascontiguousarray(arr), "L").convert("RGB")
        if arr.ndim == 3 and arr.shape[2] in (3, 4):
            return Image.fromarray(np.ascontiguousarray(arr[:, :, :3]), "RGB")
        raise ValueError(f"image array must be HxW, HxWx3 or HxWx4, got shape {arr.shape}")
    raise TypeError(f"unsupported image type {type(image).__name__}")


def encode_image(image: np.ndarray | Path | str | Image.Image,
                 encoding: ImageEncoding = ImageEncoding()) -> EncodedImage:
    """Downscale to ``encoding.max_side`` and encode; the result is deterministic."""
    im = load_image(image)
    if encoding.max_side is not None and max(im.size) > encoding.max_side:
        scale = encoding.max_side / max(im.size)
        size = (max(1, round(im.width * scale)), max(1, round(im.height * scale)))
        im = im.resize(size, Image.Resampling.LANCZOS)
    buf = io.BytesIO()
    if encoding.format == "jpeg":
        im.save(buf, format="JPEG", quality=encoding.quality)
        mime = "image/jpeg"
    else:
        im.save(buf, format="PNG")
        mime = "image/png"
    return EncodedImage(buf.getvalue(), mime, im.width, im.height)
