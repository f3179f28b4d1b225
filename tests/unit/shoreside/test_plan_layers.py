"""The plan's split into flown, current and future legs, and each coverage layer's colour scale."""

from __future__ import annotations

import numpy as np

from shoreside.ui.drawing import LAYERS, legend_for, plan_parts


def _plan() -> tuple[np.ndarray, np.ndarray]:
    wp = np.arange(20, dtype=np.float64).reshape(10, 2)
    return wp, np.array([0, 2, 5, 7], dtype=np.int64)  # legs of 2, 3, 2 and 3 points


def test_plan_splits_exactly_at_the_leg_boundaries() -> None:
    wp, starts = _plan()
    flown, now, later = plan_parts(wp, starts, 2, done=False)
    assert [len(leg) for leg in flown] == [2, 3] and [len(leg) for leg in now] == [2] and [len(leg) for leg in later] == [3]
    assert np.array_equal(np.vstack([*flown, *now, *later]), wp)
    assert np.array_equal(now[0], wp[5:7])


def test_plan_without_a_current_leg_is_all_ahead_or_all_flown() -> None:
    wp, starts = _plan()
    assert [len(p) for p in plan_parts(wp, starts, -1, done=False)] == [0, 0, 4]
    assert [len(p) for p in plan_parts(wp, starts, -1, done=True)] == [4, 0, 0]
    assert [len(p) for p in plan_parts(wp, starts, 3, done=False)] == [3, 1, 0]


def test_each_layer_has_its_own_scale() -> None:
    texts = {layer: legend_for(layer, 0.95) for layer in LAYERS}
    assert "P(W ≥ w_th)" in texts[LAYERS[0]] and "mean confidence" in texts["mean confidence"]
    assert "<span>0.5</span>" in texts["mean confidence"].split("justify-content")[1].split("</div>")[0]
    assert "left:90%" in texts["mean confidence"]  # w_th 0.95 on a 0.5-1 scale
    assert len(set(texts.values())) >= 3
