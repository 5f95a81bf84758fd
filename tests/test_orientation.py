"""Frames stored turned: which quarter turns a frame can be, from its size, stripes and EXIF tag,
and points found on the sensor's grid put back on the stored one."""

from __future__ import annotations

import numpy as np
import pytest

from rig.vision.frames import decode_bytes, image_to_view
from rig.vision.orientation import (candidate_turns, sensor_to_stored, sensor_view, stored_box, stripe_axis,
                                    to_sensor)

CALIBRATED = (64, 48)


def _fits(width, height):
    return (width, height) == CALIBRATED


def _no_stripes_asked():
    raise AssertionError("a frame in the calibration's shape needs no look at its stripes")


@pytest.mark.parametrize("k", [0, 1, 2, 3])
def test_a_pixel_of_the_sensor_lands_where_np_rot90_puts_it(k):
    sensor = np.zeros((48, 64), np.uint8)
    sensor[7, 21] = 255
    stored = np.rot90(sensor, k)
    y, x = np.argwhere(stored == 255)[0]
    assert sensor_to_stored(np.array([[21.0, 7.0]]), k, (64, 48))[0] == pytest.approx([x, y])
    assert np.array_equal(to_sensor(stored, k), sensor)


def test_a_box_on_the_sensor_covers_the_same_pixels_stored():
    sensor = np.zeros((48, 64), np.uint8)
    sensor[10:20, 30:36] = 1
    stored = np.rot90(sensor, 1)
    x0, y0, x1, y1 = stored_box((30, 10, 36, 20), 1, (64, 48))
    assert stored[y0:y1, x0:x1].sum() == sensor.sum() == 60


def test_a_frame_in_the_calibrations_shape_is_taken_as_it_is():
    assert candidate_turns(64, 48, _fits, _no_stripes_asked).turns == (0,)
    tagged = candidate_turns(64, 48, _fits, _no_stripes_asked, exif_orientation=6)
    assert tagged.turns == (0,) and "EXIF orientation 6" in tagged.why


def test_a_portrait_frame_is_one_of_the_odd_turns_the_likelier_first():
    turns = candidate_turns(48, 64, _fits, lambda: "columns")
    assert turns.turns == (3, 1) and "stripes along the stored columns" in turns.why


def test_a_portrait_frame_whose_stripes_run_along_its_rows_is_refused_with_why():
    turns = candidate_turns(48, 64, _fits, lambda: "rows")
    assert turns.turns == () and "stripes run along its stored rows" in turns.why


def test_a_square_frame_is_told_by_its_stripes():
    square = lambda w, h: (w, h) == (64, 64)                      # noqa: E731
    assert candidate_turns(64, 64, square, lambda: "columns").turns == (3, 1)
    assert candidate_turns(64, 64, square, lambda: "rows").turns == (0,)


def _striped_disc(size=(480, 640), period=12):
    """A lit disc whose brightness changes row by row (a rolling shutter's stripes)."""
    h, w = size
    yy, xx = np.mgrid[:h, :w]
    disc = np.hypot(xx - 300, yy - 220) < 60
    stripes = (yy // (period // 2)) % 2 == 0
    return (disc * np.where(stripes, 220, 30)).astype(np.uint8)


@pytest.mark.parametrize("k, axis", [(0, "rows"), (1, "columns"), (2, "rows"), (3, "columns")])
def test_the_stripes_direction_is_read_from_the_frame(k, axis):
    view = image_to_view(np.ascontiguousarray(np.rot90(_striped_disc(), k)))
    assert stripe_axis(view, 8) == axis


def test_an_unstriped_disc_shows_no_direction():
    image = (_striped_disc() > 0).astype(np.uint8) * 200
    assert stripe_axis(image_to_view(image), 8) is None


def test_the_sensor_view_keeps_the_files_exif_tag():
    view = image_to_view(np.ascontiguousarray(np.rot90(_striped_disc(), 1)))
    view.exif_orientation = 1
    turned = sensor_view(view, 1)
    assert (turned.width, turned.height) == (640, 480) and turned.exif_orientation == 1


def test_the_exif_orientation_of_a_jpeg_is_read():
    pil = pytest.importorskip("PIL.Image")
    import io
    image = pil.fromarray(_striped_disc())
    exif = pil.Exif()
    exif[274] = 6
    buffer = io.BytesIO()
    image.save(buffer, format="JPEG", exif=exif.tobytes())
    assert decode_bytes(buffer.getvalue(), "tagged.jpg").exif_orientation == 6
    plain = io.BytesIO()
    image.save(plain, format="JPEG")
    assert decode_bytes(plain.getvalue(), "plain.jpg").exif_orientation is None
