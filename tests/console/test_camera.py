"""The synthetic camera draws the instrument from its joints: every joint shows."""

from __future__ import annotations

import numpy as np

from flexbridge.learning.camera import BACKGROUND, render


def test_a_frame_is_a_deterministic_rgb_image_of_the_instrument() -> None:
    a = render(0.4, 0.2, 0.3, 0.5)
    assert a.shape == (96, 96, 3) and a.dtype == np.uint8
    assert np.array_equal(a, render(0.4, 0.2, 0.3, 0.5))
    drawn = (a != np.array(BACKGROUND, np.uint8)).any(axis=2).mean()
    assert 0.03 < drawn < 0.5  # the instrument is in the picture, and not all of it
    assert render(0, 0, 0, 0, size=(48, 64)).shape == (48, 64, 3)


def test_each_joint_changes_the_picture() -> None:
    base = render(0.6, 0.0, 0.0, 0.4).astype(int)
    for moved in (
        render(1.2, 0.0, 0.0, 0.4),  # bend
        render(0.6, 1.0, 0.0, 0.4),  # head rotation
        render(0.6, 0.0, 1.0, 0.4),  # rod rotation
        render(0.6, 0.0, 0.0, 1.0),  # jaw opening
    ):
        changed = (np.abs(moved.astype(int) - base).sum(axis=2) > 30).sum()
        assert changed > 20, changed
