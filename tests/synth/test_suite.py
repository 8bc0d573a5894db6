"""Long-split worlds: a suite of rooms and a winding lane; Builder.merge and light regions."""

import numpy as np
import pytest

from ggpt.synth.families import RoomPlan, indoor_room, make_world
from ggpt.synth.render import Renderer
from ggpt.synth.suite import WALL, lane_world, suite_world
from ggpt.synth.views import look_at
from ggpt.synth.walk import Route
from ggpt.synth.world import Builder, Light, rot_z


def _boxes_overlap(a, b, eps=1e-6) -> bool:
    return bool(((a[0] < b[1] - eps) & (b[0] < a[1] - eps)).all())


def _route_points(world, step=0.05):
    route = Route(world.meta["route"], 0.9)
    return route.at(np.arange(0, route.length, step))


@pytest.fixture(scope="module")
def suite():
    return suite_world(np.random.default_rng(11), 4)


def test_suite_rooms_are_disjoint_and_joined_by_doorways(suite):
    cells = suite.meta["cells"]
    rooms, doors = cells[:4], cells[4:]
    assert len(doors) == 3
    for i in range(4):
        for k in range(i + 1, 4):
            assert not _boxes_overlap(rooms[i][:, :2], rooms[k][:, :2])
            gap = np.maximum(rooms[k][0, :2] - rooms[i][1, :2], rooms[i][0, :2] - rooms[k][1, :2]).max()
            assert gap >= WALL - 1e-9  # rooms meet through a wall at most
    for k, d in enumerate(doors):  # each passage spans the wall between room k and k + 1
        a, b = rooms[k], rooms[k + 1]
        assert any(np.isclose(d[0, ax], a[1, ax]) and np.isclose(d[1, ax], b[0, ax]) for ax in (0, 1))
        assert 1.1 - 1e-9 <= np.ptp(d[:, :2], axis=0).max() and 2.05 <= d[1, 2] <= 2.2


def _free_2d(world, xy, height=1.5, margin=0.15):
    """By hand: the floor point at eye height lies in a cell and no obstacle reaching that height is near."""
    c = np.array([xy[0], xy[1], height])
    if not any(((c >= lo) & (c <= hi)).all() for lo, hi in world.meta["cells"]):
        return False
    return not any(((c > lo - margin) & (c < hi + margin)).all() for lo, hi in world.obstacles)


@pytest.mark.parametrize("make", ["suite", "lane"])
def test_route_runs_through_free_space_only(make, suite):
    world = suite if make == "suite" else lane_world(np.random.default_rng(5), 4)
    pts = _route_points(world)
    assert all(_free_2d(world, p) for p in pts)
    # and the brute-force check does bite: the walls and furniture are obstacles
    lo, hi = world.free_box
    probes = np.random.default_rng(0).uniform(lo[:2], hi[:2], (300, 2))
    assert not all(_free_2d(world, p) for p in probes)


def test_suite_keeps_furniture_off_the_route_and_lights_in_their_room(suite):
    pts = _route_points(suite)
    floor_obstacles = [q for q in suite.obstacles if q[0, 2] < 0.5 and np.ptp(q[:, :2], axis=0).min() > WALL + 1e-6]
    assert floor_obstacles  # furniture exists
    for lo, hi in floor_obstacles:
        inside = ((pts > lo[:2] - 0.3) & (pts < hi[:2] + 0.3)).all(1)
        assert not inside.any()
    for light in suite.lights:
        assert light.region is not None and ((light.position >= light.region[0]) & (light.position <= light.region[1])).all()


def test_lane_buildings_line_the_lane_and_never_stand_in_it():
    world = lane_world(np.random.default_rng(2), 5)
    cells = world.meta["cells"]
    tall = [q for q in world.obstacles if q[1, 2] > 5.0]  # buildings and end walls
    assert len(tall) >= 10
    for q in tall:
        for c in cells:
            assert not _boxes_overlap(q[:, :2], c[:, :2]), (q, c)
    # the lane is closed: from every corner of the route, level rays all around hit a facade
    r = Renderer(world)
    for p in world.meta["route"]:
        dirs = np.array([[np.cos(a), np.sin(a), 0.0] for a in np.linspace(0, 2 * np.pi, 16, endpoint=False)])
        hit = r.cast(np.array([p[0], p[1], 1.6]), dirs.astype(np.float32))
        assert (hit["primID"] >= 0).all() and (hit["tfar"] < 150).all()


def test_room_plan_reserves_floor_and_keeps_the_room_drawn_otherwise():
    keep = (np.array([[0.5, 0.5], [3.5, 1.7]]),)
    for seed in range(4):
        room = indoor_room(np.random.default_rng(seed), RoomPlan((5.0, 4.0), keep_free=keep))
        assert room.size[:2] == (5.0, 4.0)
        for lo, hi in room.builder.obstacles:  # chairs may stand 0.2 m past their table's reserved floor
            if lo[2] < 0.5:
                assert not _boxes_overlap(np.stack([lo[:2], hi[:2]]), keep[0] + [[0.25, 0.25], [-0.25, -0.25]])


def test_merge_with_a_quarter_turn_equals_building_turned():
    a = Builder()
    m = a.material(object())
    a.add_box([1.0, 2.0, 0.5], [2.0, 1.0, 1.0], m)
    a.add_cylinder([0.0, 0.0, 0.0], 0.2, 1.0, m, sections=6)
    merged = Builder()
    merged.material(object())  # an earlier material: the merged ones are renumbered after it
    merged.add_quad([0, 0, 0], [1, 0, 0], [0, 1, 0], 0)
    merged.merge(a, rotation=rot_z(np.pi / 2).round(), offset=(10.0, 0.0, 0.0))
    direct = Builder()
    direct.add_box([10.0 - 2.0, 1.0, 0.5], [2.0, 1.0, 1.0], 0, yaw=np.pi / 2)
    w = merged.build(lights=[], ambient=np.zeros(3), background=np.zeros(3), sky=False, free_box=np.zeros((2, 3)),
                     family="test", anchors=np.zeros((1, 3)))
    box_v = w.vertices[w.faces[2:14]]  # the box's 12 triangles, after the quad's 2
    np.testing.assert_allclose(np.sort(np.unique(box_v.reshape(-1, 3).round(5), axis=0), axis=0),
                               np.sort(np.unique(np.concatenate(direct._v).round(5), axis=0), axis=0), atol=1e-5)
    np.testing.assert_allclose(w.obstacles[0], np.stack(direct.obstacles)[0], atol=1e-9)
    assert (w.face_material[2:] == 1).all() and len(w.materials) == 2
    assert w.faces.max() == len(w.vertices) - 1
    with pytest.raises(ValueError, match="90 degrees"):
        merged.merge(a, rotation=rot_z(0.3))


def test_light_region_limits_a_light_to_its_box():
    world = make_world("indoor", 3)
    E = look_at(world.free_box.mean(0).astype(np.float64), world.anchors[0].astype(np.float64))
    K = np.array([[30.0, 0, 23.5], [0, 30.0, 17.5], [0, 0, 1]])
    base, _ = Renderer(world).render(E, K, 48, 36)
    extra = Light(color=np.array([3.0, 3.0, 3.0]), position=world.free_box.mean(0).astype(np.float64), falloff=5.0)
    world.lights.append(extra)
    lit, _ = Renderer(world).render(E, K, 48, 36)
    assert np.abs(lit - base).mean() > 0.01  # the extra light shows
    extra.region = np.array([[100.0, 100, 100], [101, 101, 101]])  # a box around nothing
    boxed, _ = Renderer(world).render(E, K, 48, 36)
    np.testing.assert_array_equal(boxed, base)
