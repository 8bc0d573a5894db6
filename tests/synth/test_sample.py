"""The embedded sample scene is present, small, complete and readable."""

from ggpt.commands.demo import sample_dir
from ggpt.io.scene import read_scene


def test_sample_scene():
    root = sample_dir()
    size = sum(p.stat().st_size for p in root.rglob("*") if p.is_file())
    assert size <= 10_000_000
    scene = read_scene(root)
    assert len(scene) == 6 and (scene.views.width, scene.views.height) == (518, 388)
    assert scene.gt is not None and scene.prior is not None
    assert scene.gt.valid.float().mean() > 0.95
