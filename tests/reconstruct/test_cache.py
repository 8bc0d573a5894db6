import torch

from ggpt.matching import MatchConfig
from ggpt.reconstruct.cache import StageCache, sfm_arrays, sfm_from, stage_key
from ggpt.sfm.pipeline import run_sfm
from ggpt.sfm.synthetic import box_room, perturb_cameras


def test_stage_key_follows_options_and_parent():
    a = stage_key("root", match=MatchConfig(), method="baseline")
    assert a == stage_key("root", match=MatchConfig(), method="baseline")
    assert a != stage_key("root", match=MatchConfig(min_overlap=0.1), method="baseline")
    assert a != stage_key("other", match=MatchConfig(), method="baseline")
    assert a != stage_key("root", match=MatchConfig(), method="prior")


def test_sfm_result_round_trips_exactly_and_only_with_its_key(tmp_path):
    room = box_room(3, 48, 36, noise_px=0.2)
    sfm = run_sfm(room.views, room.prior(perturb_cameras(room.cameras, 0.5, 0.02)), room.matches)
    arrays, meta = sfm_arrays(sfm)
    StageCache(tmp_path, resume=True).save("grounding", "k1", arrays, meta)
    assert StageCache(tmp_path, resume=True).load("grounding", "k2") is None  # another key: not finished
    assert StageCache(tmp_path, resume=False).load("grounding", "k1") is None  # not resuming: run again
    a, m = StageCache(tmp_path, resume=True).load("grounding", "k1")
    back = sfm_from(a, m)
    for k in ("points", "colors", "obs_point", "obs_view", "obs_pixel", "guidance", "guidance_mask"):
        x, y = getattr(sfm, k), getattr(back, k)
        assert x.dtype == y.dtype and torch.equal(x, y), k
    assert torch.equal(back.cameras.extrinsics, sfm.cameras.extrinsics)
    assert back.ba_converged == sfm.ba_converged and back.excluded_views == sfm.excluded_views
    assert back.ba_report["ba_decision"] == sfm.ba_report["ba_decision"]


def test_a_stage_without_its_json_counts_as_unfinished(tmp_path):
    cache = StageCache(tmp_path, resume=True)
    cache.save("prior", "k", {"x": torch.zeros(2).numpy()}, {})
    (tmp_path / "prior.json").unlink()  # killed between the arrays and the JSON
    assert cache.load("prior", "k") is None
