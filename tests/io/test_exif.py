"""The EXIF focal: both ways COLMAP reads it, and None where a photo states neither."""

import numpy as np
import pytest
from PIL import Image

from ggpt.io.exif import exif_focal_px, focal_from_tags


def _photo(path, tags, size=(400, 300)):
    exif = Image.Exif()
    ifd = exif.get_ifd(0x8769)
    for k, v in tags.items():
        ifd[k] = v
    Image.fromarray(np.zeros((size[1], size[0], 3), np.uint8)).save(path, exif=exif)
    return path


def test_35mm_equivalent_scales_with_the_longer_side(tmp_path):
    assert exif_focal_px(_photo(tmp_path / "a.jpg", {0xA405: 36})) == pytest.approx(400.0)
    assert exif_focal_px(_photo(tmp_path / "b.jpg", {0xA405: 72}, size=(300, 600))) == pytest.approx(1200.0)


def test_focal_in_mm_with_the_sensor_density(tmp_path):
    # 4 mm at 1000 px / mm: 4000 px; the same in pixels per inch (unit 2)
    assert exif_focal_px(_photo(tmp_path / "a.jpg", {0x920A: 4.0, 0xA20E: 1000.0, 0xA210: 4})) == pytest.approx(4000)
    assert focal_from_tags({0x920A: 4.0, 0xA20E: 25400.0, 0xA210: 2}, (400, 300)) == pytest.approx(4000)


def test_no_focal_without_the_tags(tmp_path):
    assert exif_focal_px(_photo(tmp_path / "a.jpg", {})) is None
    assert exif_focal_px(_photo(tmp_path / "b.jpg", {0x920A: 4.0})) is None  # mm alone says nothing in pixels
    (tmp_path / "c.jpg").write_bytes(b"not an image")
    assert exif_focal_px(tmp_path / "c.jpg") is None
