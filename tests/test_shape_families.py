"""The procedural shape families of the novel split (dyngrasp.shape_families): determinism, the union
mesh, sizes and masses, graspability, the catalogue's families, and the compound bodies in PyBullet."""

from __future__ import annotations

import hashlib
import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dyngrasp import shape_families as sf
from dyngrasp.objects import FAMILIES, MASS_RANGE, NOVEL_FAMILIES, family_of, get_object, object_names

COMPOUNDS = [f"{f}_{i:02d}" for f in sf.FAMILIES for i in range(sf.OBJECTS_PER_FAMILY)]
CONCAVE = ("mug", "bowl", "plate", "ring", "tool", "l_shape", "t_shape")


def _digest(parts) -> str:
    m = sf.union_mesh(parts)
    h = hashlib.sha1(repr(parts).encode())
    h.update(np.ascontiguousarray(m.vertices).tobytes())
    h.update(np.ascontiguousarray(m.faces).tobytes())
    return h.hexdigest()


def test_generation_is_deterministic_also_across_processes():
    first = [sf.family_object(f, 1) for f in sf.FAMILIES]
    sf.family_object.cache_clear()
    sf._union_cached.cache_clear()
    again = [sf.family_object(f, 1) for f in sf.FAMILIES]
    assert first == again
    assert first[0].parts != sf.family_object("mug", 2).parts  # different seeds give different objects
    code = ("from dyngrasp import shape_families as sf; import hashlib, numpy as np; "
            "m = sf.union_mesh(sf.family_object('mug', 3).parts); p = sf.family_object('mug', 3).parts; "
            "h = hashlib.sha1(repr(p).encode()); h.update(np.ascontiguousarray(m.vertices).tobytes()); "
            "h.update(np.ascontiguousarray(m.faces).tobytes()); print(h.hexdigest())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == _digest(sf.family_object("mug", 3).parts)  # label caches key on these bytes


def test_every_family_is_in_the_novel_split():
    names = object_names("novel")
    assert len(names) == len(set(names))
    fams = [family_of(n) for n in names]
    assert set(fams) == set(NOVEL_FAMILIES)
    for f in sf.FAMILIES:
        assert fams.count(f) == sf.OBJECTS_PER_FAMILY
    assert fams.count("primitive") == 24 and fams.count("everyday") >= 5
    assert {"mug_00", "bowl_03", "ring_05", "plate_02", "thin_box_04", "tool_01", "l_shape_00", "t_shape_05"} <= set(
        names)
    assert not set(COMPOUNDS) & set(object_names("seen"))
    obj = get_object("mug_00")
    assert obj.kind == "compound" and obj.split == "novel" and 1 < len(obj.parts) <= sf.MAX_PARTS
    hash(obj)  # a frozen dataclass used as a cache key: the parts must be hashable


def test_family_of():
    assert family_of("random_042") == "random_urdf" and family_of("random_871") == "random_urdf"
    assert family_of("duck") == "everyday" and family_of("mug") == "everyday"
    assert family_of("proc_box_00") == "primitive" and family_of("proc_sphere_23") == "primitive"
    assert family_of("mug_00") == "mug" and family_of("thin_box_03") == "thin_box"
    assert family_of("l_shape_05") == "l_shape" and family_of("ring_05") == "ring"
    assert family_of("user_cup") == "user"
    with pytest.raises(KeyError):
        family_of("teapot_00")
    assert FAMILIES[0] == "random_urdf" and set(sf.FAMILIES) < set(FAMILIES)
    assert all(family_of(n) == "random_urdf" for n in object_names("seen")[:5])


@pytest.mark.parametrize("name", COMPOUNDS)
def test_union_mesh_is_closed_centred_and_keeps_cavities(name):
    obj = get_object(name)
    m = obj.mesh()
    assert m.is_watertight and m.is_winding_consistent and m.volume > 0
    assert m.body_count == 1  # the parts are joined: one object
    lo, hi = m.bounds
    np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-6)  # body origin at the bounding box centre
    np.testing.assert_allclose(m.extents, obj.extents, atol=1e-9)
    parts = [sf.part_mesh(p) for p in obj.parts]
    assert m.volume <= sum(p.volume for p in parts) + 1e-12  # a union: overlaps counted once
    hull = m.convex_hull.volume
    if family_of(name) in CONCAVE:
        assert m.volume < 0.85 * hull, (m.volume, hull)
    if family_of(name) in ("mug", "bowl", "ring"):
        assert m.volume < 0.7 * hull, (m.volume, hull)


@pytest.mark.parametrize("name", COMPOUNDS)
def test_sizes_masses_and_graspability(name):
    obj = get_object(name)
    fam = family_of(name)
    ext = np.sort(obj.extents)
    if fam in ("plate", "thin_box"):
        assert ext[0] < 0.025  # thin stays thin: no rescaling to a 3 cm shortest side
    if fam == "plate":
        assert ext[2] <= 0.18
    assert ext[2] <= 0.25 and ext[1] <= 0.25  # fits the 50 x 50 cm workspace
    # mass from the material (the union, not its hull) times the family density, clipped
    vol = obj.mesh().volume
    assert obj.mass == pytest.approx(float(np.clip(vol * sf.DENSITY[fam], *MASS_RANGE)))
    assert MASS_RANGE[0] <= obj.mass <= 0.4
    if fam in ("mug", "bowl"):
        assert obj.mass < sf.DENSITY[fam] * obj.mesh().convex_hull.volume * 0.6
    # walls at least 4 mm: every part's thinnest side
    for kind, dims, _, _ in obj.parts:
        thin = min(dims) if kind == "box" else min(2 * dims[0], dims[1])
        assert thin >= 0.004 - 1e-9, (kind, dims)
    # something to close the gripper on: the local thickness (inwards along the normal) of most of the
    # surface is well inside the Panda's 8 cm opening
    m = obj.mesh()
    pts, fidx = m.sample(400, return_index=True, seed=0)
    n = m.face_normals[fidx]
    loc, ray_idx, _ = m.ray.intersects_location(pts - 1e-5 * n, -n, multiple_hits=False)
    depth = np.full(len(pts), np.inf)
    depth[ray_idx] = np.linalg.norm(loc - pts[ray_idx], axis=1)
    assert np.median(depth) <= 0.06 and (depth <= 0.08).mean() > 0.5, np.median(depth)


def _mug_sim(name: str = "mug_00", position=(0.1, -0.2, 0.3), rotvec=(0.3, -0.2, 0.9)):
    from envs.sim import Sim

    sim = Sim()
    obj = get_object(name)
    q = Rotation.from_rotvec(rotvec).as_quat()
    sim.create_object("mug", obj, list(position), q)
    return sim, obj, np.asarray(position, dtype=float), Rotation.from_quat(q)


def test_pybullet_compound_has_one_collision_shape_per_part_and_renders_every_part():
    sim, obj, p, R = _mug_sim()
    try:
        uid = sim.body_id("mug")
        col = sim.client.getCollisionShapeData(uid, -1)
        assert len(col) == len(obj.parts) == 16
        assert sim.client.getDynamicsInfo(uid, -1)[0] == pytest.approx(obj.mass)
        parts = sim.shape_parts("mug")
        assert len(parts) == len(obj.parts)
        (T_link,) = sim.link_frame_poses("mug", [-1])
        np.testing.assert_allclose(T_link[:3, 3], p, atol=1e-9)
        for sp, (kind, dims, pos, quat) in zip(parts, obj.parts):
            assert sp.link == -1 and np.allclose(sp.rgba, obj.rgba)
            world = sp.mesh.copy()
            world.apply_transform(T_link)
            # back into the part frame expected from the catalogue: a box / cylinder centred there
            Rp = R * Rotation.from_quat(quat)
            local = Rp.inv().apply(np.asarray(world.vertices) - (p + R.apply(pos)))
            half = np.asarray(dims) / 2 if kind == "box" else np.array([dims[0], dims[0], dims[1] / 2])
            np.testing.assert_allclose(local.max(axis=0), half, atol=1e-6)
            np.testing.assert_allclose(local.min(axis=0), -half, atol=1e-6)
    finally:
        sim.close()


def test_a_compound_pybullet_would_truncate_is_refused():
    from dataclasses import replace

    from envs.sim import Sim

    obj = get_object("mug_00")
    big = replace(obj, name="big", parts=obj.parts + obj.parts[:1])  # 17: pybullet keeps 16 of an array
    sim = Sim()
    try:
        with pytest.raises(ValueError, match="17 parts"):
            sim.create_object("big", big, [0.0, 0.0, 0.3])
    finally:
        sim.close()


def test_mug_cavity_is_empty_in_pybullet_and_in_the_mesh():
    sim, obj, p, R = _mug_sim(rotvec=(0.0, 0.0, 0.7))
    try:
        c = sim.client
        disc = next(part for part in obj.parts if part[0] == "cylinder")  # the bottom, on the mug's axis
        axis_xy = np.asarray(disc[2][:2])
        cavity = np.array([*axis_xy, 0.0])  # body frame: the middle of the mug's height, on its axis
        wall = np.asarray(obj.parts[6][2])  # the centre of wall box 6, opposite the handle
        m = obj.mesh()
        assert not m.contains([cavity])[0] and m.contains([wall])[0]
        assert obj.mesh().convex_hull.contains([cavity])[0]  # a one-mesh mug would fill the cavity
        probe = sim.create_box("probe", [0.001] * 3, (p + R.apply(cavity)).tolist(), mass=0.0)
        gap = min(cp[8] for cp in c.getClosestPoints(sim.body_id("mug"), probe, 1.0))
        assert gap > 0.015  # the inner wall is > 1.5 cm away: nothing there
        assert "probe" not in sim.penetration("mug")
        sim.set_pose("probe", (p + R.apply(wall)).tolist(), [0, 0, 0, 1])
        assert sim.penetration("mug").get("probe", 0.0) > 0.001  # the probe can find a part
        # a ray down the axis passes the rim and stops on the bottom's top face
        top, bottom = p + R.apply(cavity + [0, 0, 0.2]), p + R.apply(cavity - [0, 0, 0.2])
        hit = c.rayTest(top.tolist(), bottom.tolist())[0]
        assert hit[0] == sim.body_id("mug")
        z_floor = disc[2][2] + disc[1][1] / 2  # top of the bottom disc (body frame)
        assert R.inv().apply(np.asarray(hit[3]) - p)[2] == pytest.approx(z_floor, abs=1e-3)
        # the project's ray-cast renderer sees the same: down the axis the floor, beside it the rim
        from envs.render import RaycastRenderer

        sim.remove_body("probe")
        ren = RaycastRenderer(sim)
        ren.add_body("mug")
        axis_w = p + R.apply(cavity)
        T = np.eye(4)
        T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # optical axis straight down
        T[:3, 3] = [axis_w[0], axis_w[1], p[2] + 0.4]
        K = np.array([[200.0, 0, 64], [0, 200.0, 64], [0, 0, 1]])
        img = ren.render(K, T, 128, 128)
        rim = obj.extents[2] / 2  # the top of the mug, body frame
        assert img.depth[64, 64] == pytest.approx(0.4 - z_floor, abs=2e-3)
        ring = img.depth[img.depth > 0]
        assert ring.min() == pytest.approx(0.4 - rim, abs=2e-3)  # the rim, nearest to the camera
    finally:
        sim.close()


def test_resting_rotation_of_compounds():
    from envs.tasks.clutter import _hull_planes, resting_rotation

    for name in ("plate_00", "thin_box_02", "ring_01", "bowl_02", "mug_03", "tool_01", "t_shape_02"):
        obj = get_object(name)
        _, d, v = _hull_planes(obj)
        assert (d > 0).all()  # the body origin (centre of mass) is inside the hull
        for seed in range(6):
            rest = resting_rotation(obj, Rotation.random(random_state=seed))
            z = rest.apply(v)[:, 2]
            low = rest.apply(v)[z < z.min() + 1e-6]
            assert len(low) >= 3 and np.ptp(low[:, 0]) * np.ptp(low[:, 1]) > 1e-6, name  # a hull face on the support
            if name.startswith("plate"):
                assert abs(rest.as_matrix()[2, 2]) > 0.999  # a plate never stands on its rim


def test_clutter_with_novel_objects_stays_on_the_table():
    import gymnasium as gym

    import envs  # noqa: F401  (registers the scenes)

    env = gym.make("ClutterGrasp-v0", obs_mode="state", objects="novel")
    try:
        _, info = env.reset(seed=7)
        kinds = [get_object(o["object"]).kind for o in info["objects"]]
        assert kinds.count("compound") >= 3, [o["object"] for o in info["objects"]]
        compounds = {o["name"] for o, k in zip(info["objects"], kinds) if k == "compound"}
        act = np.zeros(env.action_space.shape, dtype=np.float32)
        for _ in range(10):
            _, _, term, trunc, info = env.step(act)
            assert not (term or trunc)
            for o in info["objects"]:
                assert o["position"][2] > -0.05, o["object"]
        # (a round primitive may roll out of the workspace; the compounds rest where they settled)
        now = {o["name"]: o for o in info["objects"]}
        assert compounds <= set(now)
        for name in compounds:
            assert 0.0 < now[name]["position"][2] < 0.1, now[name]["object"]
            assert np.linalg.norm(now[name]["linear_velocity"]) < 0.05, now[name]["object"]
    finally:
        env.close()


@pytest.mark.parametrize("name", ["mug_00", "plate_00", "ring_00"])
def test_labeller_finds_grasps_on_the_real_surface(name):
    from dyngrasp.labels.object_labels import compute_object_labels

    lab = compute_object_labels(get_object(name).mesh(), n_views=40, name=name)
    assert lab.source == "mesh"  # watertight as it is: not repaired, not the convex hull
    assert len(lab) > 100
    assert float(np.max(lab.widths)) <= 0.08
