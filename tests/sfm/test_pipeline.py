import torch

from ggpt.sfm.bundle_adjustment import BAConfig
from ggpt.sfm.bench import camera_errors
from ggpt.sfm.pipeline import SfMConfig, excluded_views, run_sfm
from ggpt.sfm.synthetic import BOX_HI, BOX_LO, box_cameras, box_room, perturb_cameras
from ggpt.types import Cameras


def _observing_views(res):
    views = [set() for _ in range(len(res.points))]
    for p, v in zip(res.obs_point.tolist(), res.obs_view.tolist()):
        views[p].add(v)
    return views


def test_exact_matches_and_cameras_give_exact_points_and_guidance():
    room = box_room(4, 64, 48)
    prior = room.prior()
    res = run_sfm(room.views, prior, room.matches)
    # exact cameras: BA cannot explain the held-out matches better, so the prior's cameras are kept
    assert not res.ba_converged and res.ba_report["ba_decision"] == "rejected" and res.excluded_views == []
    assert res.cameras is prior.cameras
    assert len(res.points) > 0.5 * 4 * 64 * 48 and torch.isfinite(res.points).all()
    # X_s lies on the walls and reprojects exactly onto every observation
    lo, hi = torch.tensor(BOX_LO), torch.tensor(BOX_HI)
    to_wall = torch.minimum((res.points - lo).abs(), (res.points - hi).abs()).amin(1)
    assert to_wall.max() < 1e-4
    P = res.cameras.proj[res.obs_view]
    p = (P @ torch.cat([res.points[res.obs_point], torch.ones(len(res.obs_point), 1)], 1)[..., None])[..., 0]
    assert (p[:, :2] / p[:, 2:] - res.obs_pixel).norm(dim=1).max() < 1e-2
    # a guided pixel holds the average of the points that project (rounded) onto it: within a pixel's footprint
    err = (res.guidance[res.guidance_mask] - room.points[res.guidance_mask]).norm(dim=1)
    assert err.median() < 0.02 and res.guidance_mask.float().mean() > 0.5
    assert all(len(v) >= 2 for v in _observing_views(res))
    assert set(res.timings) >= {"time_masks_s", "time_anchors_s", "time_ba_s", "time_dlt_s", "time_guidance_s",
                                "time_total_s"}
    assert res.colors.shape == res.points.shape and res.obs_pixel.shape == (len(res.obs_point), 2)


def test_pipeline_refines_perturbed_cameras():
    room = box_room(4, 96, 72, noise_px=0.2)
    prior_cams = perturb_cameras(room.cameras, 1.0, 0.05)
    res = run_sfm(room.views, room.prior(prior_cams, point_noise=0.05), room.matches)
    assert res.ba_converged
    before, after = camera_errors(prior_cams, room.cameras), camera_errors(res.cameras, room.cameras)
    assert after["rel_rot_deg"] < 0.1 * before["rel_rot_deg"]
    assert after["centre"] < 0.2 * before["centre"]


def test_a_view_without_matches_is_reported_and_left_out(caplog):
    room = box_room(4, 64, 48)
    touches = (room.matches.pairs == 3).any(1)
    room.matches.certainty[touches] = 0.0
    prior_cams = perturb_cameras(room.cameras, 1.0, 0.05)
    res = run_sfm(room.views, room.prior(prior_cams), room.matches)
    assert res.excluded_views == [3] and "000003" in caplog.text
    assert torch.equal(res.cameras.extrinsics[3], prior_cams.extrinsics[3])
    assert res.ba_converged and not torch.equal(res.cameras.extrinsics[1], prior_cams.extrinsics[1])
    assert len(res.points) > 0 and torch.isfinite(res.points).all() and torch.isfinite(res.guidance).all()
    assert not (res.obs_view == 3).any() and not res.guidance_mask[3].any()


def test_two_identical_views_give_no_points_from_that_pair_and_no_nan():
    cams = box_cameras(3, 64, 48, seed=1)
    ext = cams.extrinsics.clone()
    ext[1] = ext[0]
    room = box_room(cameras=Cameras(ext, cams.intrinsics, 64, 48))
    res = run_sfm(room.views, room.prior(), room.matches)
    assert torch.isfinite(res.points).all() and torch.isfinite(res.guidance).all()
    assert torch.isfinite(res.cameras.extrinsics).all()
    views = _observing_views(res)
    assert len(views) > 0 and all(not v <= {0, 1} for v in views)  # every point is seen by view 2 too

    only_pair = box_room(cameras=Cameras(ext[:2], cams.intrinsics[:2], 64, 48))
    res = run_sfm(only_pair.views, only_pair.prior(), only_pair.matches)
    assert len(res.points) == 0 and not res.guidance_mask.any()
    assert torch.isfinite(res.cameras.extrinsics).all()


def test_excluded_views_counts_both_directions():
    from ggpt.types import Matches

    matches = Matches.from_dense(torch.zeros(3, 3, 2, 2, 2), torch.zeros(3, 3, 2, 2), torch.zeros(3, 3, 2, 2))
    m = torch.zeros(len(matches.pairs), 2, 2, dtype=torch.bool)
    m[matches.pair(0, 1), 0, 0] = True  # 0 -> 1 only: 0 and 1 are matched, 2 is not
    assert excluded_views(matches, m) == [2]
    assert excluded_views(matches, m, min_matches=2) == [0, 1, 2]


def test_without_ba_the_prior_cameras_are_used():
    room = box_room(3, 64, 48)
    prior = room.prior(perturb_cameras(room.cameras))
    res = run_sfm(room.views, prior, room.matches, SfMConfig(run_ba=False))
    assert res.cameras is prior.cameras and not res.ba_converged


def test_views_that_fail_the_acceptance_test_are_held_back_and_ba_runs_again(monkeypatch):
    """At scale a blamed view keeps its prior pose and the others are adjusted again (SfMConfig.ba_retries)."""
    import ggpt.sfm.pipeline as sp

    room = box_room(5, 64, 48, noise_px=0.2)
    prior_cams = perturb_cameras(room.cameras, 1.0, 0.05)
    calls = []
    real_ba, real_accept = sp.bundle_adjust, sp.accept_ba

    def spy_ba(*args, held=(), **kwargs):
        calls.append(sorted(held))
        return real_ba(*args, held=held, **kwargs)

    def blame_view_2_first(*args, **kwargs):
        ok, why, info = real_accept(*args, **kwargs)
        if len(calls) == 1:
            return False, "view 2: held-out error 0.5 px -> 3 px", {**info, "blamed_views": [2]}
        return ok, why, info

    monkeypatch.setattr(sp, "bundle_adjust", spy_ba)
    monkeypatch.setattr(sp, "accept_ba", blame_view_2_first)
    res = run_sfm(room.views, room.prior(prior_cams, point_noise=0.05), room.matches,
                  SfMConfig(retry_min_views=4, max_held_back=0.5))
    assert calls == [[], [2]]
    assert res.ba_converged and res.ba_report["ba_held_back_views"] == [2]
    assert "kept the prior's poses" in res.ba_report["ba_reason"]
    assert torch.allclose(res.cameras.extrinsics[2], prior_cams.extrinsics[2])  # held at its prior pose
    assert not torch.allclose(res.cameras.extrinsics[1], prior_cams.extrinsics[1])
    # below retry_min_views nothing is retried: the prior's cameras are kept
    calls.clear()
    res = run_sfm(room.views, room.prior(prior_cams, point_noise=0.05), room.matches, SfMConfig())
    assert calls == [[]] and not res.ba_converged and res.ba_report["ba_held_back_views"] == []


def test_depth_relief_matches_the_slow_twin_and_gates_the_focal():
    import numpy as np

    from ggpt.sfm.pipeline import depth_relief

    cams = box_cameras(3, 64, 48)
    g = torch.Generator().manual_seed(0)
    pts = torch.rand(600, 3, generator=g) * 2 - 1
    view = torch.randint(0, 3, (600,), generator=g)
    slow = []
    for v in range(3):  # one point at a time: world -> camera by the 4 x 4 matrix, numpy's percentiles
        E = np.eye(4)
        E[:3] = cams.extrinsics[v, :3].double().numpy()
        z = np.array([(E @ np.append(p, 1.0))[2] for p in pts[view == v].double().numpy()])
        z = z[z > 0]
        q10, q50, q90 = np.percentile(z, [10, 50, 90])
        slow.append((q90 - q10) / q50)
    assert abs(depth_relief(pts, view, cams, [0, 1, 2]) - sorted(slow)[1]) < 1e-5
    assert np.isnan(depth_relief(pts[:5], view[:5], cams, [0, 1, 2]))  # too few points to say
    # the box room's walls are shallow from every camera (relief 0.26): BA keeps the prior's focal (by
    # default) or refines it under a tight prior at the prior's; asked for no relief, it refines it freely
    room = box_room(6, 96, 72, noise_px=0.2)
    prior = room.prior(perturb_cameras(room.cameras, 1.0, 0.05), point_noise=0.05)
    start = prior.cameras.intrinsics[:, 0, 0].mean()
    fixed = run_sfm(room.views, prior, room.matches)
    assert 0.1 < fixed.ba_report["ba_depth_relief"] < 0.4 and fixed.ba_converged
    assert not fixed.ba_report["ba_refine_focal"] and fixed.ba_report["ba_focal_prior"] == 0.0
    assert torch.allclose(fixed.cameras.intrinsics[:, 0, 0], start.expand(6))
    shallow = run_sfm(room.views, prior, room.matches, SfMConfig(shallow_focal_prior=0.005))
    assert shallow.ba_converged and shallow.ba_report["ba_refine_focal"]
    assert shallow.ba_report["ba_focal_prior"] == 0.005
    assert shallow.ba_report["ba_focal"].startswith("regularised") and "relief" in shallow.ba_report["ba_focal"]
    assert (shallow.cameras.intrinsics[:, 0, 0] / start - 1).abs().max() < 0.05
    free = run_sfm(room.views, prior, room.matches, SfMConfig(deep_min_relief=0.0))
    assert free.ba_converged and free.ba_report["ba_refine_focal"] and free.ba_report["ba_focal_prior"] == 0.0
    assert not torch.allclose(free.cameras.intrinsics[:, 0, 0], prior.cameras.intrinsics[:, 0, 0])


def test_the_trust_region_is_wider_where_the_surface_has_depth_relief(monkeypatch):
    import ggpt.sfm.pipeline as sp

    seen = []
    real_accept = sp.accept_ba

    def spy_accept(*args, **kwargs):
        seen.append(args[4].max_rotation_change_deg)
        return real_accept(*args, **kwargs)

    monkeypatch.setattr(sp, "accept_ba", spy_accept)
    room = box_room(6, 96, 72, noise_px=0.2)
    prior = room.prior(perturb_cameras(room.cameras, 1.0, 0.05), point_noise=0.05)
    run_sfm(room.views, prior, room.matches)  # the room's walls are shallow (relief 0.26): 6 deg
    run_sfm(room.views, prior, room.matches, SfMConfig(deep_min_relief=0.2))  # deep enough: 10 deg
    assert seen == [6.0, 10.0]


def test_the_focal_is_free_only_where_the_caller_the_field_of_view_and_the_relief_allow_it():
    from ggpt.sfm.pipeline import focal_is_free

    room = box_room(4, 96, 72)
    cams = room.cameras
    views = [0, 1, 2, 3]
    fov = float(torch.rad2deg(2 * torch.atan(cams.width / 2 / cams.intrinsics[:, 0, 0].double().mean())))
    assert focal_is_free(cams, views, 0.5, SfMConfig())[0] == (fov >= 40.0)
    free, why = focal_is_free(cams, views, 0.5, SfMConfig(focal_min_fov_deg=fov - 1.0))
    assert free and why.startswith("refined")
    free, why = focal_is_free(cams, views, 0.5, SfMConfig(focal_min_fov_deg=fov + 1.0))
    assert not free and "field of view" in why
    for relief in (0.39, float("nan")):  # NaN: nothing in front to measure, counts as shallow
        free, why = focal_is_free(cams, views, relief, SfMConfig(focal_min_fov_deg=0.0))
        assert not free and "relief" in why
    given = SfMConfig(focal_min_fov_deg=0.0, ba=BAConfig(refine_focal=False))
    assert focal_is_free(cams, views, 0.5, given) == (False, "fixed (given)")


def test_the_focal_gets_a_prior_only_where_the_relief_alone_would_fix_it():
    from ggpt.sfm.pipeline import focal_is_free, shallow_focal_prior

    room = box_room(4, 96, 72)
    cams, views = room.cameras, [0, 1, 2, 3]
    fov = float(torch.rad2deg(2 * torch.atan(cams.width / 2 / cams.intrinsics[:, 0, 0].double().mean())))
    assert SfMConfig().shallow_focal_prior == 0.0  # opt-in: by default the relief fixes the focal
    sigma = 0.005
    wide = SfMConfig(focal_min_fov_deg=fov - 1.0, shallow_focal_prior=sigma)
    for relief in (0.39, float("nan")):  # shallow, or nothing to measure: the relief would fix it
        assert not focal_is_free(cams, views, relief, wide)[0]
        assert shallow_focal_prior(cams, views, relief, wide) == sigma
    assert focal_is_free(cams, views, 0.5, wide)[0] and shallow_focal_prior(cams, views, 0.5, wide) == 0.0
    narrow = SfMConfig(focal_min_fov_deg=fov + 1.0, shallow_focal_prior=sigma)  # fixed for the field of view
    assert shallow_focal_prior(cams, views, 0.2, narrow) == 0.0
    given = SfMConfig(focal_min_fov_deg=0.0, ba=BAConfig(refine_focal=False), shallow_focal_prior=sigma)
    assert shallow_focal_prior(cams, views, 0.2, given) == 0.0
    assert shallow_focal_prior(cams, views, 0.2, SfMConfig(focal_min_fov_deg=0.0, shallow_focal_prior=0.0)) == 0.0
