import numpy as np
import pytest
from PIL import Image

from ggpt.io.images import read_image, read_views, working_size
from ggpt.types import ValidationError


def test_working_size_keeps_aspect():
    assert working_size(1036, 776) == (518, 388)
    assert working_size(540, 360) == (518, 345)


def test_rgb_png_resized_to_working_width(tmp_path):
    a = (np.random.rand(60, 80, 3) * 255).astype(np.uint8)
    Image.fromarray(a).save(tmp_path / "a.png")
    img, size = read_image(tmp_path / "a.png", target_width=40)
    assert size == (80, 60) and img.shape == (30, 40, 3) and img.dtype == np.float32
    full, _ = read_image(tmp_path / "a.png", target_width=None)
    assert np.allclose(full, a / 255.0)


def test_16bit_grayscale_and_rgba_and_jpeg(tmp_path):
    g16 = (np.arange(20 * 30).reshape(20, 30) * 100).astype(np.uint16)
    Image.fromarray(g16).save(tmp_path / "g16.png")
    img, _ = read_image(tmp_path / "g16.png", target_width=None)
    assert img.shape == (20, 30, 3)
    assert np.allclose(img[..., 0], g16 / 65535.0, atol=1e-6)
    Image.fromarray((np.ones((10, 10)) * 128).astype(np.uint8), mode="L").save(tmp_path / "g.png")
    assert np.allclose(read_image(tmp_path / "g.png", None)[0], 128 / 255)
    rgba = np.zeros((10, 10, 4), np.uint8)
    rgba[..., 0] = 255
    rgba[..., 3] = 128
    Image.fromarray(rgba, mode="RGBA").save(tmp_path / "a.png")
    assert np.allclose(read_image(tmp_path / "a.png", None)[0][..., 0], 128 / 255, atol=1e-2)
    Image.fromarray((np.random.rand(16, 16, 3) * 255).astype(np.uint8)).save(tmp_path / "j.jpg", quality=95)
    assert read_image(tmp_path / "j.jpg", None)[0].shape == (16, 16, 3)


def test_exif_orientation_is_applied(tmp_path):
    a = np.zeros((20, 40, 3), np.uint8)
    a[:, :5] = 255  # a white band on the left
    im = Image.fromarray(a)
    exif = im.getexif()
    exif[0x0112] = 6  # rotate 90 degrees clockwise to display
    im.save(tmp_path / "r.jpg", exif=exif, quality=100)
    img, size = read_image(tmp_path / "r.jpg", target_width=None)
    assert size == (20, 40) and img.shape == (40, 20, 3)
    assert img[:5].mean() > 0.9  # the band is now on top


def test_corrupt_and_missing_images_name_the_file(tmp_path):
    (tmp_path / "bad.png").write_bytes(b"not a png")
    with pytest.raises(ValidationError, match="bad.png"):
        read_image(tmp_path / "bad.png")
    with pytest.raises(FileNotFoundError, match="nope.png"):
        read_image(tmp_path / "nope.png")


def test_views_must_share_a_size(tmp_path):
    Image.fromarray(np.zeros((20, 40, 3), np.uint8)).save(tmp_path / "a.png")
    Image.fromarray(np.zeros((40, 40, 3), np.uint8)).save(tmp_path / "b.png")
    with pytest.raises(ValidationError, match="b.png"):
        read_views([tmp_path / "a.png", tmp_path / "b.png"], target_width=40)
