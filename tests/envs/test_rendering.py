"""The shared pygame canvas: world-to-pixel mapping and headless frames."""

import numpy as np

from impenv.envs.rendering import Canvas


def test_world_to_pixel_mapping_has_y_up():
    c = Canvas("rgb_array", bounds=(-1.0, 1.0, -1.0, 1.0), size=(200, 200))
    assert c.px((-1.0, 1.0)) == (0, 0)
    assert c.px((1.0, -1.0)) == (200, 200)
    assert c.px((0.0, 0.5)) == (100, 50)
    c.close()


def test_rgb_frame_shows_what_was_drawn():
    c = Canvas("rgb_array", bounds=(0.0, 1.0, 0.0, 1.0), size=(100, 80))
    c.clear((255, 255, 255))
    blank = c.present()
    assert blank.dtype == np.uint8 and blank.shape == (80, 100, 3)
    c.circle((0.2, 0.2), 0.05, (255, 0, 0))
    c.arrow((0.5, 0.5), (0.3, 0.0), (0, 0, 255))
    frame = c.present()
    row, col = 80 - int(0.2 * 80), int(0.2 * 80)
    assert tuple(frame[row, col]) == (255, 0, 0)
    assert np.any(frame[:, :, 2] > frame[:, :, 0])  # the blue arrow is there
    assert not np.array_equal(frame, blank)
    c.close()
