import numpy as np

from ggpt.io.ply import read_ply, write_ply


def test_ply_roundtrip_with_colour_and_scalars(tmp_path):
    pts = np.random.rand(50, 3).astype(np.float32)
    col = np.random.rand(50, 3)
    conf = np.random.rand(50)
    write_ply(tmp_path / "a.ply", pts, col, {"confidence": conf})
    d = read_ply(tmp_path / "a.ply")
    assert np.allclose(np.stack([d["x"], d["y"], d["z"]], 1), pts)
    assert np.array_equal(d["red"], (col[:, 0] * 255 + 0.5).astype(np.uint8))
    assert np.allclose(d["confidence"], conf, atol=1e-6)
    header = (tmp_path / "a.ply").read_bytes().split(b"end_header")[0].decode()
    assert "property float confidence" in header and "element vertex 50" in header
