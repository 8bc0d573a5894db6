"""The focal length a photo's EXIF states, in pixels of that photo.

Two ways, in COLMAP's order: ``FocalLengthIn35mmFilm`` (the focal a 36 mm wide frame would
have, so f_px = f35 / 36 * the longer side), else ``FocalLength`` (mm) with the sensor's pixel
density (``FocalPlaneXResolution`` per ``FocalPlaneResolutionUnit``). None when neither is there.
"""

from __future__ import annotations

from pathlib import Path

FRAME_WIDTH_MM = 36.0
UNIT_MM = {2: 25.4, 3: 10.0, 4: 1.0, 5: 0.001}  # FocalPlaneResolutionUnit: inch, cm, mm, um
TAGS = {"FocalLength": 0x920A, "FocalPlaneXResolution": 0xA20E, "FocalPlaneResolutionUnit": 0xA210,
        "FocalLengthIn35mmFilm": 0xA405}


def exif_focal_px(path: str | Path) -> float | None:
    """The focal length in pixels of the image at ``path`` from its EXIF, or None."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            size = im.size
            tags = dict(im.getexif().get_ifd(0x8769))  # the Exif sub-IFD holds the focal tags
    except (OSError, ValueError, SyntaxError):
        return None
    return focal_from_tags(tags, size)


def focal_from_tags(tags: dict, size: tuple[int, int]) -> float | None:
    """The focal in pixels from EXIF tag values {tag id: value} of an image of ``size`` (W, H)."""
    f35 = _number(tags.get(TAGS["FocalLengthIn35mmFilm"]))
    if f35 and f35 > 0:
        return f35 / FRAME_WIDTH_MM * max(size)
    f_mm = _number(tags.get(TAGS["FocalLength"]))
    res = _number(tags.get(TAGS["FocalPlaneXResolution"]))
    unit = UNIT_MM.get(int(_number(tags.get(TAGS["FocalPlaneResolutionUnit"])) or 2))
    if f_mm and f_mm > 0 and res and res > 0 and unit:
        return f_mm * res / unit
    return None


def _number(value) -> float | None:
    if value is None:
        return None
    try:
        if isinstance(value, tuple) and len(value) == 2:  # an unreduced rational
            return float(value[0]) / float(value[1]) if value[1] else None
        return float(value)
    except (TypeError, ValueError, ZeroDivisionError):
        return None
