import numpy as np
import pytest

from recovlm.perception.color import largest_blob
from recovlm.perception.detector import (Box, Detector, DetectorUnavailableError, OwlVitDetector,
                                         make_detector)
from recovlm.perception.overlay import draw_boxes
from recovlm.tasks.registry import make_task


def test_owlvit_without_local_weights_fails_clearly(tmp_path):
    with pytest.raises(DetectorUnavailableError, match="never downloads"):
        OwlVitDetector(tmp_path / "no-such-model")
    with pytest.raises(DetectorUnavailableError, match="owlvit:PATH"):
        make_detector("owlvit", None, {})
    with pytest.raises(ValueError, match="unknown detector"):
        make_detector("detic", None, {})


def test_oracle_box_matches_the_projected_object():
    task = make_task("rotation-wrist")
    try:
        task.reset(0)
        det = task.detector
        assert isinstance(det, Detector) and det.name == "oracle"
        (box,) = det.detect(None, ["yellow block"], camera="top")
        centre = task.world.project("top", task.world.body_pos("block"))
        assert box.x0 <= centre[0] <= box.x1 and box.y0 <= centre[1] <= box.y1
        assert box.source == "oracle"
        with pytest.raises(ValueError):
            det.detect(None, ["cat"], camera="top")
    finally:
        task.close()


def test_overlay_draws_one_blue_outline_around_the_box():
    image = np.full((120, 160, 3), 200, np.uint8)
    out = draw_boxes(image, [Box("bottle", 40, 30, 90, 100)])
    assert (image == 200).all()  # the input is not modified
    blob = largest_blob(out, "blue")
    assert blob is not None
    x0, y0, x1, y1 = blob.bbox
    assert abs(x0 - 37) <= 1 and abs(y0 - 27) <= 1 and abs(x1 - 93) <= 1 and abs(y1 - 103) <= 1
