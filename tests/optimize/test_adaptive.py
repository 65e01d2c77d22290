"""Instance-adaptive choice: the features, the labels and the nearest-centroid rule."""

from __future__ import annotations

import numpy as np

from recovlm.optimize.adaptive import NearestCentroid, label_scenes, scene_features


def test_features_are_pixel_statistics_of_the_first_frame():
    img = np.full((100, 200, 3), 200, np.uint8)
    img[10:30, 150:170] = (20, 40, 230)  # a blue square at the upper right
    f = scene_features({"top": img})
    assert f.shape == (4 + 4 * 3,)
    blue = 4 + 3 * 2  # red, green, blue, yellow: share, u, v each
    assert f[blue] == np.float64(400 / 20000)
    assert abs(f[blue + 1] - 159.5 / 200) < 1e-9 and abs(f[blue + 2] - 19.5 / 100) < 1e-9
    assert len(scene_features({"top": img, "side": img})) == 2 * len(f)


def test_labels_prefer_the_single_best_on_ties():
    assert label_scenes([[1.0, 1.0], [0.2, 0.9], [0.5, 0.1]]) == [0, 1, 0]
    assert label_scenes([[0.0, 0.3, 0.3], [0.3, 0.3, 0.3]]) == [1, 0]


def test_nearest_centroid_learns_a_split_and_degrades_to_one_label():
    x = np.array([[0.0, 5.0], [0.1, 4.0], [1.0, 5.0], [0.9, 6.0]])
    rule = NearestCentroid().fit(x, [0, 0, 1, 1])
    assert rule.predict([[0.05, 5.0], [0.95, 5.0]]) == [0, 1]
    assert NearestCentroid().fit(x, [0] * 4).predict(x) == [0] * 4
