"""Grasp labels: antipodal physics, object labels and their cache, scene labels, the oracle detector."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest
import trimesh

from dyngrasp.detection import GraspDetector, OracleDetector
from dyngrasp.geometry import RGBDFrame, intrinsics_from_fov, look_at
from dyngrasp.grasps import GraspSet
from dyngrasp.grippers import PANDA
from dyngrasp.labels import MU_LIST, MeshCaster, antipodal_scores, object_labels, scene_grasps
from dyngrasp.labels.object_labels import cached_path, generate_views, labels_cache_dir, view_rotations
from dyngrasp.labels.scene_labels import OccupancyGrid, collides
from dyngrasp.pointcloud import rays

FAST = dict(n_views=60, n_angles=6, spacing=0.008)  # quick label grids for the tests
ALL = 10 ** 6  # max_per_object: no cap


def _kw(cache) -> dict:
    return dict(cache_dir=cache, label_kw=FAST, max_per_object=ALL)


def box(ext=(0.04, 0.05, 0.06)) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=ext)


def grasp(t, x, y, w=0.08, d=0.02) -> GraspSet:
    x, y = np.asarray(x, float), np.asarray(y, float)
    R = np.stack([x, y, np.cross(x, y)], axis=1)
    return GraspSet(np.atleast_2d(t), R[None], [w], [d], [1.0], frame="object")


def twisted(a: float) -> list[float]:
    return [np.cos(a), np.sin(a), 0.0]


@pytest.fixture(scope="module")
def box_caster() -> MeshCaster:
    return MeshCaster(box())


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> str:
    return str(tmp_path_factory.mktemp("labels"))


# ---------------------------------------------------------------- antipodal physics
def test_box_parallel_faces(box_caster):
    r = antipodal_scores(box_caster, grasp((0, 0, 0.03), (0, 0, -1), (1, 0, 0)), PANDA)
    assert r.mu[0] == pytest.approx(0.2) and r.valid[0] and not r.collision[0]
    assert r.contact_width[0] == pytest.approx(0.04, abs=1e-5)
    np.testing.assert_allclose(r.contacts[0, :, 0], [-0.02, 0.02], atol=1e-5)


@pytest.mark.parametrize("angle,mu", [(0.1, 0.2), (0.3, 0.4), (0.5, 0.6), (0.7, 1.0)])
def test_box_twisted_closing_axis(box_caster, angle, mu):
    """Closing axis tilted by `angle` from the face normal: min friction tan(angle)."""
    r = antipodal_scores(box_caster, grasp((0, 0, 0.03), (0, 0, -1), twisted(angle)), PANDA)
    assert r.min_friction[0] == pytest.approx(np.tan(angle), rel=1e-4)
    assert r.mu[0] == pytest.approx(mu)


def test_octahedron_fails():
    """Faces at 54.7 degrees to the closing line: tan = sqrt(2) > 1.2, no force closure."""
    v = 0.03 * np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]])
    c = MeshCaster(trimesh.convex.convex_hull(v))
    r = antipodal_scores(c, grasp((0, 0.004, 0.03), (0, 0, -1), (1, 0, 0), d=0.027), PANDA)
    assert r.valid[0]
    assert r.min_friction[0] == pytest.approx(np.sqrt(2), rel=1e-3)
    assert r.mu[0] == -1


def test_invalid_grasps(box_caster):
    up, across = (0, 0, -1), (1, 0, 0)
    beside = grasp((0.1, 0, 0.03), up, across)
    too_small = grasp((0, 0, 0.03), up, across, w=0.03)  # both jaws start inside the box
    one_inside = grasp((0.025, 0, 0.03), up, across, w=0.02)  # jaw A at x = 0.015 is inside
    above = grasp((0, 0, 0.1), up, across)  # closing line above the box
    g = GraspSet.concatenate([beside, too_small, one_inside, above])
    r = antipodal_scores(box_caster, g, PANDA)
    assert (r.mu == -1).all() and not r.valid.any()
    assert np.isnan(r.contacts).all()


def test_vectorised_equals_single(box_caster):
    gs = [grasp((0, 0, 0.03), (0, 0, -1), twisted(a)) for a in np.linspace(0, 1.2, 9)]
    gs.append(grasp((0.1, 0, 0.03), (0, 0, -1), (1, 0, 0)))
    r = antipodal_scores(box_caster, GraspSet.concatenate(gs), PANDA)
    for i, g in enumerate(gs):
        assert antipodal_scores(box_caster, g, PANDA).mu[0] == r.mu[i]


def _step_prism() -> trimesh.Trimesh:
    """4 cm wide block whose +x face steps out by 5 mm for y > 0 (extruded 5 cm along z)."""
    v2 = np.array([[-0.02, -0.03], [0.02, -0.03], [0.02, 0.0], [0.025, 0.0], [0.025, 0.03], [-0.02, 0.03]])
    f2 = np.array([[2, 3, 4], [2, 4, 5], [2, 5, 0], [2, 0, 1]])
    m = trimesh.creation.extrude_triangulation(v2, f2, 0.05)
    m.apply_translation((0, 0, -0.025))
    assert m.is_watertight
    return m


def test_pad_touches_a_protrusion_first():
    """The central line meets the face at x = 0.02, the pad line 5 mm higher the step at 0.025."""
    c = MeshCaster(_step_prism())
    g = grasp((0, -0.005, 0.025), (0, 0, -1), (1, 0, 0), d=0.025)
    central = antipodal_scores(c, g, PANDA, pads=False)
    assert central.contact_width[0] == pytest.approx(0.04, abs=1e-5) and central.mu[0] == pytest.approx(0.2)
    r = antipodal_scores(c, g, PANDA)
    assert r.contact_width[0] == pytest.approx(0.045, abs=1e-5)
    assert r.contacts[0, 1, 0] == pytest.approx(0.025, abs=1e-5)
    assert r.min_friction[0] == pytest.approx(0.01 / 0.045, rel=1e-3)
    assert r.mu[0] == pytest.approx(0.4)


def test_palm_collision():
    """A tall narrow bar grasped from above around its middle: the palm (6 cm above the tips) is inside it."""
    c = MeshCaster(box((0.03, 0.03, 0.2)))
    g = grasp((0, 0, 0.0), (0, 0, -1), (1, 0, 0), d=0.01)
    r = antipodal_scores(c, g, PANDA)
    assert r.valid[0] and r.collision[0] and r.mu[0] == -1
    # the same grasp on a short box reaches past the top: no palm contact
    r2 = antipodal_scores(MeshCaster(box((0.03, 0.03, 0.04))), grasp((0, 0, 0.02), (0, 0, -1), (1, 0, 0), d=0.01),
                          PANDA)
    assert r2.mu[0] == pytest.approx(0.2) and not r2.collision[0]


def test_mesh_checks():
    with pytest.raises(ValueError, match="no triangles"):
        MeshCaster(trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), int)))
    bad = box()
    v = bad.vertices.copy()
    v[0, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        MeshCaster(trimesh.Trimesh(v, bad.faces, process=False))
    flat = trimesh.Trimesh([[0, 0, 0], [0.05, 0, 0], [0.05, 0.05, 0], [0, 0.05, 0]], [[0, 1, 2], [0, 2, 3]])
    with pytest.raises(ValueError, match="degenerate"):
        MeshCaster(flat)
    with pytest.raises(ValueError, match="Trimesh"):
        MeshCaster("box")  # type: ignore[arg-type]
    assert MeshCaster(box()).source == "mesh"


def test_non_watertight_fallbacks(caplog):
    b = box()
    holed = trimesh.Trimesh(b.vertices, b.faces[1:], process=False)  # one triangle missing
    c = MeshCaster(holed)
    assert c.source == "repaired" and c.mesh.is_watertight
    tube = trimesh.creation.cylinder(radius=0.02, height=0.06, sections=24)
    side = np.abs(tube.face_normals[:, 2]) < 0.5
    open_tube = trimesh.Trimesh(tube.vertices, tube.faces[side], process=False)  # both caps missing
    with caplog.at_level("WARNING"):
        c2 = MeshCaster(open_tube)
    assert c2.source == "convex_hull" and c2.mesh.is_watertight
    assert "convex hull" in caplog.text
    r = antipodal_scores(c2, grasp((0, 0, 0.03), (0, 0, -1), (1, 0, 0)), PANDA)
    assert r.mu[0] == pytest.approx(0.2)


# ---------------------------------------------------------------- object labels
def test_views_and_rotations():
    v = generate_views(300)
    assert v.shape == (300, 3)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0)
    R = view_rotations(v, np.arange(12) * np.pi / 12)
    assert R.shape == (300, 12, 3, 3)
    np.testing.assert_allclose(R[:, :, :, 0], np.broadcast_to(-v[:, None], (300, 12, 3)))
    np.testing.assert_allclose(np.einsum("vaji,vajk->vaik", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    assert np.allclose(np.linalg.det(R), 1.0)


def test_object_labels_box(cache):
    lab = object_labels(box(), cache_dir=cache, **FAST)
    assert len(lab) > 100
    assert set(np.unique(lab.mu)).issubset(set(np.float32(MU_LIST)))
    assert (lab.widths > 0).all() and (lab.widths.astype(float) <= PANDA.max_width + 1e-6).all()
    g = lab.grasps()
    assert g.frame == "object" and len(g) == len(lab) and (g.object_ids == -1).all()
    np.testing.assert_allclose(g.scores, 1.1 - lab.mu.astype(float), atol=1e-6)
    # the best grasps close across a face pair: width = the box side (4, 5 or 6 cm) + the 1 cm margin,
    # up to 1/cos(atan 0.2) = +2 % for a tilted closing axis
    best = g[np.nonzero(lab.mu == np.float32(0.2))[0]]
    assert len(best) > 10
    side = best.widths[:, None] - 0.01 - np.array([0.04, 0.05, 0.06])[None]
    assert ((side > -1e-4) & (side < 0.0013)).any(1).all()
    # re-scoring the stored candidates reproduces their mu
    re = antipodal_scores(MeshCaster(box()), GraspSet(g.translations, g.rotations, np.full(len(g), PANDA.max_width),
                                                      g.depths, g.scores, frame="object"), PANDA)
    np.testing.assert_allclose(re.mu, lab.mu, atol=1e-6)
    # only approaches within 60 degrees of the inward normal
    n = lab.normals[lab.point_idx.astype(int)]
    assert (np.einsum("ij,ij->i", g.approaches, n) < -np.cos(np.deg2rad(60)) + 1e-6).all()
    for k in ("points", "candidates", "valid", "kept", "seconds"):
        assert k in lab.counts


def test_cache_hit_and_key(cache):
    cyl = trimesh.creation.cylinder(radius=0.02, height=0.07, sections=24)
    t0 = time.perf_counter()
    a = object_labels(cyl, cache_dir=cache, **FAST)
    t_build = time.perf_counter() - t0
    path = cached_path(cyl, PANDA, cache, **FAST)
    assert path.exists() and path.parent == labels_cache_dir(cache)
    assert not [p for p in os.listdir(cache) if "tmp" in p]
    t0 = time.perf_counter()
    b = object_labels(cyl, cache_dir=cache, **FAST)
    t_hit = time.perf_counter() - t0
    assert t_hit < t_build / 3
    # a fresh computation gives the numbers a cache hit gives (results must not depend on a warm cache)
    for f in ("points", "normals", "views", "angles", "depths", "point_idx", "view_idx", "angle_idx", "depth_idx",
              "mu", "widths"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
        assert getattr(a, f).dtype == getattr(b, f).dtype, f
    # another gripper -> another key and other labels
    narrow = PANDA.scaled(0.6, "narrow")
    assert cached_path(cyl, narrow, cache, **FAST) != path
    c = object_labels(cyl, narrow, cache_dir=cache, **FAST)
    assert c.gripper_key == narrow.key() != a.gripper_key
    assert (c.widths.astype(float) <= narrow.max_width + 1e-6).all()
    # another mesh -> another key
    assert cached_path(trimesh.creation.cylinder(radius=0.021, height=0.07, sections=24), PANDA, cache,
                       **FAST) != path
    # a corrupt entry is rebuilt
    path.write_bytes(b"garbage")
    d = object_labels(cyl, cache_dir=cache, **FAST)
    np.testing.assert_array_equal(d.mu, a.mu)


def test_cache_env_var(tmp_path, monkeypatch):
    monkeypatch.setenv("DYNGRASP_CACHE", str(tmp_path))
    assert labels_cache_dir() == tmp_path / "labels"
    object_labels(box((0.03, 0.03, 0.03)), n_views=20, n_angles=4, spacing=0.01)
    assert len(list((tmp_path / "labels").glob("*.npz"))) == 1


def test_labels_cli(tmp_path, capsys):
    from dyngrasp.app.cli import main

    folder = tmp_path / "objs"
    folder.mkdir()
    box((0.03, 0.04, 0.05)).export(folder / "block.obj")
    args = ["labels", "build", "--objects", str(folder), "--cache-dir", str(tmp_path / "c"), "--workers", "1",
            "--no-progress"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "1 built" in out and "s/object" in out
    assert main(args) == 0
    assert "1 cached" in capsys.readouterr().out
    assert main(["labels", "build", "--objects", "nonsense-split"]) == 2


# ---------------------------------------------------------------- scene labels
def render(meshes_T, eye=(0.0, -0.3, 0.5), target=(0.0, 0.0, 0.0), size=(128, 96), table=True) -> RGBDFrame:
    """Depth image of posed meshes (and a table top at z = 0) by ray casting."""
    parts = []
    for m, T in meshes_T:
        mm = m.copy()
        mm.apply_transform(T)
        parts.append(mm)
    if table:
        table_T = trimesh.transformations.translation_matrix((0, 0, -0.01))
        parts.append(trimesh.creation.box(extents=(1.0, 1.0, 0.02), transform=table_T))
    scene = MeshCaster(trimesh.util.concatenate(parts))
    W, H = size
    K = intrinsics_from_fov(W, H, 50.0)
    T = look_at(np.array(eye), np.array(target))
    d = rays(K, (H, W)).reshape(-1, 3)
    dw = d @ T[:3, :3].T
    dist, _ = scene.cast(np.broadcast_to(T[:3, 3], dw.shape), dw)
    z = np.where(np.isfinite(dist), dist / np.linalg.norm(d, axis=1), 0.0).reshape(H, W)
    return RGBDFrame(np.zeros((H, W, 3), np.uint8), z.astype(np.float32), K, T)


def on_table(x: float, y: float, h: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (x, y, h / 2)
    return T


def _finger_boxes_hit_aabb(g_world: GraspSet, lo, hi, gripper=PANDA) -> np.ndarray:
    """Brute force: any of 400 points per finger/palm box inside an axis-aligned box."""
    u = np.linspace(0, 1, 8)
    out = np.zeros(len(g_world), bool)
    for i in range(len(g_world)):
        d, w = g_world.depths[i], g_world.widths[i]
        L, fw, h, pd = gripper.finger_length, gripper.finger_width, gripper.height, gripper.palm_depth
        pts = []
        for x0, x1, y0, y1 in [(d - L, d, -w / 2 - fw, -w / 2), (d - L, d, w / 2, w / 2 + fw),
                               (d - L - pd, d - L, -w / 2 - fw, w / 2 + fw)]:
            X, Y, Z = np.meshgrid(x0 + (x1 - x0) * u, y0 + (y1 - y0) * u, -h / 2 + h * u, indexing="ij")
            pts.append(np.stack([X, Y, Z], -1).reshape(-1, 3))
        p = np.concatenate(pts) @ g_world.rotations[i].T + g_world.translations[i]
        out[i] = ((p > lo + 1e-3) & (p < hi - 1e-3)).all(1).any()
    return out


def test_collides_neighbour_and_table():
    a, b = box((0.04, 0.04, 0.04)), box((0.04, 0.04, 0.08))
    Ta, Tb = on_table(0, 0, 0.04), on_table(0.065, 0, 0.08)  # b spans x 0.045 .. 0.085
    grid = OccupancyGrid([(MeshCaster(a), Ta), (MeshCaster(b), Tb)], pitch=0.004)
    own = np.array([1], dtype=np.uint64)
    top = grasp((0, 0, 0.04), (0, 0, -1), (1, 0, 0), w=0.05, d=0.02).transformed(np.eye(4), "world")
    assert not collides(top, own, grid, PANDA)[0]  # right finger at x 0.025 .. 0.035: 1 cm from b
    wide = grasp((0, 0, 0.04), (0, 0, -1), (1, 0, 0), w=0.08, d=0.02).transformed(np.eye(4), "world")
    assert collides(wide, own, grid, PANDA)[0]  # right finger at x 0.04 .. 0.05 inside b
    assert collides(wide, np.array([2], dtype=np.uint64), grid, PANDA)[0]  # as a grasp of b: a is in the way
    assert not collides(wide, own, OccupancyGrid([(MeshCaster(a), Ta)]), PANDA)[0]
    # along y there is nothing, but a deep grasp puts the fingers below the table
    side = grasp((0, 0, 0.04), (0, 0, -1), (0, 1, 0), w=0.05, d=0.02).transformed(np.eye(4), "world")
    deep = grasp((0, 0, 0.04), (0, 0, -1), (0, 1, 0), w=0.05, d=0.045).transformed(np.eye(4), "world")
    assert not collides(side, own, grid, PANDA)[0]
    assert collides(deep, own, grid, PANDA, table_z=0.0)[0]
    assert not collides(deep, own, grid, PANDA, table_z=None)[0]


def test_scene_grasps_filters(cache):
    a, b = box((0.04, 0.04, 0.04)), box((0.04, 0.04, 0.08))
    Ta, Tb = on_table(0, 0, 0.04), on_table(0.065, 0, 0.08)
    frame = render([(a, Ta), (b, Tb)])
    # no visibility filter here: b hides part of a, and only the collision filter is under test
    alone = scene_grasps({1: (a, Ta)}, frame, visible_radius=None, **_kw(cache))
    both = scene_grasps({1: (a, Ta), 2: (b, Tb)}, frame, visible_radius=None, **_kw(cache))
    assert both.frame == "camera" and set(np.unique(both.object_ids)) == {1, 2}
    assert np.isfinite(both.translations).all() and (np.diff(both.scores) <= 1e-12).all()
    ga = both[np.nonzero(both.object_ids == 1)[0]].transformed(frame.T_world_cam, "world")
    assert 0 < len(ga) < len(alone)
    # no kept grasp of a puts a finger or the palm into b or below the table
    lo, hi = Tb[:3, 3] - 0.02, Tb[:3, 3] + 0.02
    lo[2], hi[2] = 0.0, 0.08
    assert not _finger_boxes_hit_aabb(ga, lo, hi).any()
    assert not _finger_boxes_hit_aabb(ga, np.array([-1, -1, -1.0]), np.array([1, 1, 0.0])).any()
    # without the neighbour some of the removed grasps did hit b
    ga_alone = alone.transformed(frame.T_world_cam, "world")
    assert _finger_boxes_hit_aabb(ga_alone, lo, hi).any()
    # the labelled grasps (on the table, no visibility filter) include ones below the table
    no_table = scene_grasps({1: (a, Ta)}, frame, table_z=None, visible_radius=None, **_kw(cache))
    assert len(no_table) > len(scene_grasps({1: (a, Ta)}, frame, visible_radius=None, **_kw(cache)))


def test_visibility_filter(cache):
    a = box((0.04, 0.04, 0.04))
    Ta = on_table(0, 0, 0.04)
    top_view = render([(a, Ta)], eye=(0.0, 0.0, 0.5), target=(0.0, 0.0, 0.0), table=False)
    g = scene_grasps({1: (a, Ta)}, top_view, table_z=None, **_kw(cache))
    g_all = scene_grasps({1: (a, Ta)}, top_view, table_z=None, visible_radius=None, **_kw(cache))
    assert 0 < len(g) < len(g_all)
    tw = g.transformed(top_view.T_world_cam, "world")
    # seen from straight above (no table) only the top face (z = 0.04) and rims within 1 cm are visible
    assert (tw.translations[:, 2] > 0.04 - 0.0101).all()
    # an object outside the view gives nothing
    far = scene_grasps({1: (a, on_table(2.0, 0, 0.04))}, top_view, **_kw(cache))
    assert len(far) == 0


def test_empty_scenes(cache):
    a = box((0.04, 0.04, 0.04))
    frame = render([(a, on_table(0, 0, 0.04))])
    empty_depth = RGBDFrame(frame.rgb, np.zeros_like(frame.depth), frame.K, frame.T_world_cam)
    for g in (scene_grasps({}, frame), scene_grasps({1: (a, on_table(0, 0, 0.04))}, empty_depth, cache_dir=cache,
                                                     label_kw=FAST, max_per_object=ALL)):
        assert isinstance(g, GraspSet) and len(g) == 0 and g.frame == "camera"
        assert g.to_graspnet().shape == (0, 17)


# ---------------------------------------------------------------- oracle
def _oracle_scene(cache):
    a, b = box((0.04, 0.04, 0.04)), trimesh.creation.cylinder(radius=0.02, height=0.07, sections=24)
    poses = {3: (a, on_table(-0.04, 0, 0.04)), 7: (b, on_table(0.05, 0.0, 0.07))}
    frame = render([(a, poses[3][1]), (b, poses[7][1])])
    return poses, frame


def test_oracle_noise_tier(cache):
    poses, frame = _oracle_scene(cache)
    clean = OracleDetector(**_kw(cache))
    assert isinstance(clean, GraspDetector)
    clean.set_scene(poses)
    g0 = clean.detect(frame)
    assert len(g0) > 200 and set(np.unique(g0.object_ids)) == {3, 7}
    noisy = OracleDetector(**_kw(cache), translation_noise=0.01, rotation_noise_deg=5.0, seed=1)
    noisy.set_scene(poses)
    g1 = noisy.detect(frame)
    assert len(g1) == len(g0)
    # noise does not touch the scores and both are sorted stably: rows correspond
    dt = g1.translations - g0.translations
    assert np.std(dt) == pytest.approx(0.01, rel=0.15)
    rel = np.einsum("nji,njk->nik", g0.rotations, g1.rotations)
    ang = np.rad2deg(np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    assert np.mean(ang) == pytest.approx(5.0 * np.sqrt(2 / np.pi), rel=0.15)
    # reproducible with the same seed, different with another
    again = OracleDetector(**_kw(cache), translation_noise=0.01, rotation_noise_deg=5.0, seed=1)
    again.set_scene(poses)
    np.testing.assert_array_equal(again.detect(frame).translations, g1.translations)
    # missed detections, top_k, NMS
    miss = OracleDetector(**_kw(cache), miss_rate=0.5, seed=0)
    miss.set_scene(poses)
    assert len(miss.detect(frame)) == pytest.approx(len(g0) / 2, rel=0.15)
    top = OracleDetector(**_kw(cache), top_k=10, nms=(0.03, np.deg2rad(30)))
    top.set_scene(poses)
    gt = top.detect(frame)
    assert len(gt) == 10 and gt.scores[0] == pytest.approx(g0.scores[0])
    gone = OracleDetector(**_kw(cache), miss_object_rate=1.0)
    gone.set_scene(poses)
    assert len(gone.detect(frame)) == 0


def test_oracle_mask(cache):
    poses, frame = _oracle_scene(cache)
    det = OracleDetector(**_kw(cache))
    det.set_scene(poses)
    full = det.detect(frame)
    mask = np.zeros(frame.shape, bool)
    mask[:, : frame.shape[1] // 2] = True  # left half of the image
    half = det.detect(frame, mask)
    assert 0 < len(half) < len(full)
    u = frame.K[0, 0] * half.translations[:, 0] / half.translations[:, 2] + frame.K[0, 2]
    assert (u < frame.shape[1] // 2).all()
    assert len(det.detect(frame, np.zeros(frame.shape, bool))) == 0
    with pytest.raises(ValueError):
        OracleDetector(miss_rate=1.5)


# ---------------------------------------------------------------- full-size run
@pytest.mark.slow
def test_full_object_labels_rate(tmp_path):
    from dyngrasp.objects import get_object

    t0 = time.perf_counter()
    lab = object_labels(get_object("random_009"), cache_dir=tmp_path)
    dt = time.perf_counter() - t0
    assert lab.counts["points"] > 200 and len(lab) > 10_000
    assert dt < 45.0, f"{dt:.1f} s for one object (target <= 10 s on an idle 2-core machine)"
