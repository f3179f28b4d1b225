"""Dependencies the project relies on without importing them: checked against the installed versions."""

from __future__ import annotations

import numpy as np


def test_viser_encodes_pngs_exactly_with_the_installed_opencv() -> None:
    """opencv-python-headless is there only for viser's PNG encoder; a new major release must still round-trip."""
    import cv2
    import imageio.v3 as iio
    from viser._image_encoding import cv2_imencode_with_fallback

    rgba = (np.random.default_rng(1).random((50, 70, 4)) * 255).astype(np.uint8)
    png = cv2_imencode_with_fallback("png", rgba, jpeg_quality=None, channel_ordering="rgb")
    back = iio.imread(png, extension=".png")
    assert int(cv2.__version__.split(".")[0]) >= 4
    assert back.shape == rgba.shape and np.array_equal(back, rgba)
