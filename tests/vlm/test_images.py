from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from recovlm.vlm.images import ImageEncoding, encode_image, load_image


def test_downscale_keeps_aspect_and_encodes_jpeg(frame):
    enc = encode_image(frame)
    assert enc.mime == "image/jpeg"
    assert (enc.width, enc.height) == (640, 480)  # already under the 768 cap
    small = encode_image(frame, ImageEncoding(max_side=320))
    assert (small.width, small.height) == (320, 240)
    im = Image.open(io.BytesIO(small.data))
    assert im.format == "JPEG" and im.size == (320, 240)
    assert small.data_uri.startswith("data:image/jpeg;base64,")


def test_png_and_no_cap(frame):
    enc = encode_image(frame, ImageEncoding(max_side=None, format="png"))
    assert enc.mime == "image/png"
    back = np.asarray(Image.open(io.BytesIO(enc.data)))
    assert np.array_equal(back, frame)  # PNG is lossless


def test_encoding_is_deterministic(frame):
    assert encode_image(frame).data == encode_image(frame.copy()).data


def test_quality_changes_size(frame):
    lo = encode_image(frame, ImageEncoding(quality=30))
    hi = encode_image(frame, ImageEncoding(quality=95))
    assert len(lo.data) < len(hi.data)


def test_exif_orientation_applied(tmp_path):
    # A 40x20 (wide) image stored with orientation 6 ("rotate 90 CW to display"): it must
    # come out 20 wide and 40 high, and its top row must be the stored left column.
    arr = np.zeros((20, 40, 3), np.uint8)
    arr[:, :5] = (255, 0, 0)  # red stripe on the left of the stored pixels
    im = Image.fromarray(arr)
    exif = Image.Exif()
    exif[0x0112] = 6
    path = tmp_path / "rotated.jpg"
    im.save(path, format="JPEG", exif=exif.tobytes(), quality=95)
    out = load_image(path)
    assert out.size == (20, 40)
    top = np.asarray(out)[:3].mean(axis=(0, 1))
    assert top[0] > 200 and top[1] < 60  # stored left column is now on top
    enc = encode_image(path, ImageEncoding(max_side=20))
    assert (enc.width, enc.height) == (10, 20)


def test_missing_file_names_path(tmp_path):
    missing = tmp_path / "nope.png"
    with pytest.raises(FileNotFoundError, match="nope.png"):
        encode_image(missing)


def test_bad_arrays():
    with pytest.raises(ValueError, match="shape"):
        encode_image(np.zeros((4, 4, 2), np.uint8))
    with pytest.raises(ValueError, match="uint8"):
        encode_image(np.full((4, 4, 3), 7, np.int32))
    # float in [0, 1], grayscale and RGBA are accepted
    assert encode_image(np.ones((4, 4, 3), np.float32)).width == 4
    assert encode_image(np.zeros((4, 4), np.uint8)).width == 4
    assert encode_image(np.zeros((4, 4, 4), np.uint8)).width == 4


def test_bad_encoding_options():
    with pytest.raises(ValueError):
        ImageEncoding(format="gif")  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        ImageEncoding(quality=0)
