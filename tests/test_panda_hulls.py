"""The Panda hand's collision hulls (dyngrasp.panda_hulls) against known geometry and against PyBullet."""

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from dyngrasp.labels.antipodal import MeshCaster
from dyngrasp.panda_hulls import (
    PYBULLET_MARGIN,
    SceneSolid,
    hull_collision,
    hull_pad,
    hull_penetration,
    panda_hulls,
)

# top-down grasp: approach x = world -z, closing y = world +y, height z = world +x
R_DOWN = np.stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]], axis=1)


def _box_solid(extents, centre, R=None) -> SceneSolid:
    R = np.eye(3) if R is None else R
    m = trimesh.creation.box(extents=extents)
    caster = MeshCaster(m)
    pts, _ = trimesh.sample.sample_surface_even(m, int(m.area / 0.0015 ** 2), seed=0)
    pts = np.vstack([pts, m.vertices]) @ R.T + centre

    def inside(x):
        return caster.cast_front((x - centre) @ R, np.broadcast_to([0.3, 0.5, 0.81], x.shape))[2]

    return SceneSolid(pts, inside, pts.min(axis=0), pts.max(axis=0))


def _lowest_finger_point(width: float, t: np.ndarray, depth: float) -> float:
    _, left, right = panda_hulls()
    o = t + depth * R_DOWN[:, 0]
    fingers = (left.shifted(width / 2), right.shifted(-width / 2))
    return min(float((h.vertices @ R_DOWN.T + o)[:, 2].min()) for h in fingers)


def test_hull_geometry_is_the_panda_hand():
    hand, left, right = panda_hulls()
    ext = np.ptp(hand.vertices, axis=0)
    assert ext[1] == pytest.approx(0.2044, abs=2e-3)  # the 20.8 cm wide hand body (y = closing)
    assert left.vertices[:, 0].max() == pytest.approx(0.0, abs=1e-6)  # fingertips at the tip frame's origin
    assert left.vertices[:, 1].min() == pytest.approx(0.0, abs=3e-4) and right.vertices[:, 1].max() < 3e-4
    opened = left.shifted(0.03)
    assert opened.vertices[:, 1].min() == pytest.approx(0.03, abs=3e-4)
    assert opened.depth(np.array([[-0.01, 0.035, 0.0]]))[0] > 0  # inside the opened left finger
    assert opened.depth(np.array([[-0.01, 0.0, 0.0]]))[0] < 0  # between the fingers


def test_penetration_of_a_box_and_the_table():
    t = np.array([0.0, 0.0, 0.10])
    tip_z = _lowest_finger_point(0.06, t, 0.02)
    table = (np.array([0.0, 0.0, tip_z + 0.004]), np.array([0.0, 0.0, 1.0]))  # table top 4 mm above the tips
    args = (t[None], R_DOWN[None], np.array([0.06]), np.array([0.02]))
    obj, tab = hull_penetration(*args, [], table)
    assert obj[0] == 0.0 and tab[0] == pytest.approx(0.004, abs=1e-6)
    # a 4 cm box between the open fingers: no overlap; a 7 cm box: each finger 5 mm into it
    free = _box_solid((0.03, 0.04, 0.03), np.array([0.0, 0.0, tip_z + 0.02]))
    wide = _box_solid((0.03, 0.07, 0.03), np.array([0.0, 0.0, tip_z + 0.02]))
    assert hull_penetration(*args, [free])[0][0] == 0.0
    assert hull_penetration(*args, [wide])[0][0] == pytest.approx(0.005, abs=1e-3)
    col = hull_collision(np.array([0.0, 0.0, 0.0005]), np.array([-1.0, PYBULLET_MARGIN + 0.0005, -1.0]))
    assert col.tolist() == [False, True, True]


def test_hull_pad_follows_the_finger_face():
    rec = np.array(hull_pad().recess).reshape(6, 5)
    assert np.nanmax(np.abs(rec[0])) < 2e-4  # flat near the fingertip
    assert 0.0015 < rec[-1, 2] < 0.0025  # about 2 mm recessed at the back of the pad


@pytest.mark.parametrize("seed", range(3))
def test_penetration_agrees_with_pybullet(seed):
    """PyBullet's own depth between the hand and a box (its margins removed) matches hull_penetration:
    within 1.5 mm for overlaps up to 5 mm, a lower bound beyond."""
    pb = pytest.importorskip("pybullet")
    from envs.gripper_trial import hand_pose, hand_urdf

    rng = np.random.default_rng(seed)
    R = Rotation.from_rotvec(rng.normal(0, 0.3, 3)).as_matrix() @ R_DOWN
    t, width = np.array([0.0, 0.0, 0.2]), 0.05
    c = pb.connect(pb.DIRECT)
    try:
        T = hand_pose(t, R, 0.02)
        hand = pb.loadURDF(hand_urdf(), T[:3, 3].tolist(), Rotation.from_matrix(T[:3, :3]).as_quat().tolist(),
                           useFixedBase=True, physicsClientId=c)
        for j in (0, 1):
            pb.resetJointState(hand, j, width / 2, physicsClientId=c)
        checked = 0
        for k in range(12):
            ext = rng.uniform(0.02, 0.06, 3)
            Rb = R if k % 2 else Rotation.from_rotvec(rng.normal(0, 0.2, 3)).as_matrix() @ R
            if k < 8:  # in front of the fingertips, overlapping them by up to 4 mm
                local = [0.02 + ext[0] / 2 - rng.uniform(-0.002, 0.004), rng.uniform(-0.04, 0.04), 0.0]
            else:  # anywhere near the hand
                local = [0.02 + rng.uniform(-0.03, 0.0), rng.choice([-1, 1]) * rng.uniform(0.02, 0.06),
                         rng.uniform(-0.01, 0.01)]
            centre = t + R @ np.array(local)
            shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=(ext / 2).tolist(), physicsClientId=c)
            box = pb.createMultiBody(0, shape, -1, centre.tolist(), Rotation.from_matrix(Rb).as_quat().tolist(),
                                     physicsClientId=c)
            cps = pb.getClosestPoints(hand, box, 0.0, physicsClientId=c)
            pb.removeBody(box, physicsClientId=c)
            depth_pb = max([-cp[8] for cp in cps], default=0.0) - PYBULLET_MARGIN  # a box has no margin
            ours = hull_penetration(t[None], R[None], np.array([width]), np.array([0.02]),
                                    [_box_solid(ext, centre, Rb)])[0][0]
            if depth_pb > 0.005:  # deep: a lower bound, but a collision either way
                assert 0.003 < ours <= depth_pb + 1e-3
            elif depth_pb > 0.001 or ours > 0.001:  # shallow overlaps, which decide near misses
                assert ours == pytest.approx(depth_pb, abs=1.5e-3)
                checked += 1
            else:
                assert ours < 0.0015 and depth_pb < 0.0015
        assert checked >= 2
    finally:
        pb.disconnect(c)
