"""The flat-pad contact model (dyngrasp.labels.pad_contacts) and the evaluator protocols that use it."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from dyngrasp.evaluation.protocols import PROTOCOLS, Protocol, get_protocol
from dyngrasp.grippers import GRASPNET_EVAL
from dyngrasp.labels.antipodal import MeshCaster, antipodal_arrays
from dyngrasp.labels.pad_contacts import PANDA_PAD, PadGeometry, pad_arrays
from dyngrasp.panda_hand import panda_box_test

# gripper frame = mesh frame: approach x = -z (top down), closing y = +y, height z = x cross y = +x
X, Y = np.array([[0.0, 0.0, -1.0]]), np.array([[0.0, 1.0, 0.0]])


def _rot_z(deg: float) -> np.ndarray:
    return trimesh.transformations.rotation_matrix(np.deg2rad(deg), [0, 0, 1])


def _pad(mesh: trimesh.Trimesh, tip_z: float, width: float = 0.07, centre=(0.0, 0.0)):
    c = np.array([[centre[0], centre[1], tip_z]])
    return pad_arrays(MeshCaster(mesh), c, X, Y, np.array([width]), PANDA_PAD)


def test_box_across_parallel_faces_passes_at_lowest_mu():
    r = _pad(trimesh.creation.box(extents=(0.04, 0.04, 0.05)), tip_z=-0.01)
    assert r.valid[0] and not r.collision[0]
    assert r.mu[0] == 0.2 and r.min_friction[0] == pytest.approx(0.0, abs=1e-9)
    assert r.contact_width[0] == pytest.approx(0.04, abs=1e-6)


def test_tilted_box_touches_at_its_edges_with_the_pad_normal():
    """A cube turned 30 degrees about the vertical: the pads meet two opposite vertical edges. Both contact
    normals are the pads' (y), so tan(alpha) is the edges' offset along the height axis over their distance
    apart: (cos 30 - sin 30) / (sin 30 + cos 30) = 0.268 for a cube. The central line hits the faces, tilted
    30 degrees: tan 30 = 0.577."""
    cube = trimesh.creation.box(extents=(0.04, 0.04, 0.04))
    cube.apply_transform(_rot_z(30.0))
    r = _pad(cube, tip_z=-0.01)
    expected = (np.cos(np.pi / 6) - np.sin(np.pi / 6)) / (np.sin(np.pi / 6) + np.cos(np.pi / 6))
    spacing = PANDA_PAD.height / (PANDA_PAD.cols - 1)  # the edges are found to within half a column
    assert r.valid[0] and not r.collision[0]
    assert abs(r.min_friction[0] - expected) < spacing / 0.05 + 1e-6
    assert r.mu[0] <= 0.4
    line = antipodal_arrays(MeshCaster(cube), np.array([[0.0, 0.0, -0.01]]), X, Y, np.array([0.07]),
                            GRASPNET_EVAL, pads=False)
    assert line.min_friction[0] == pytest.approx(np.tan(np.pi / 6), abs=1e-3) and line.mu[0] == 0.6


def test_sphere_meets_both_pads_at_its_extreme_points():
    r = _pad(trimesh.creation.icosphere(subdivisions=4, radius=0.025), tip_z=-0.02)
    assert r.valid[0] and r.mu[0] == 0.2
    np.testing.assert_allclose(r.contacts[0, :, 1], [-0.025, 0.025], atol=1e-3)


def test_jaw_that_touches_nothing_is_empty_and_a_pad_inside_is_a_collision():
    box = trimesh.creation.box(extents=(0.04, 0.04, 0.05))
    beside = _pad(box, tip_z=-0.01, centre=(0.0, 0.06))  # 6 cm to the side: neither jaw reaches the box
    assert not beside.valid[0] and beside.mu[0] == -1.0 and not beside.collision[0]
    above = _pad(box, tip_z=0.08)  # the fingertips stop 5.5 cm above the box
    assert not above.valid[0] and above.mu[0] == -1.0
    inside = _pad(box, tip_z=-0.01, width=0.03)  # 3 cm opening on a 4 cm box
    assert inside.collision[0] and not inside.valid[0] and inside.mu[0] == -1.0


def test_opening_is_capped_at_the_grippers():
    """A 10 cm grasp on a 9 cm box: the Panda opens 8 cm, so its pads start inside the box."""
    r = _pad(trimesh.creation.box(extents=(0.04, 0.09, 0.05)), tip_z=-0.01, width=0.10)
    assert r.collision[0] and r.mu[0] == -1.0


def test_pad_geometry_validation():
    with pytest.raises(ValueError, match="rows"):
        PadGeometry(length=0.04, height=0.02, max_opening=0.08, rows=1)
    with pytest.raises(ValueError, match="length"):
        PadGeometry(length=0.0, height=0.02, max_opening=0.08)
    dx, dz = PANDA_PAD.offsets()
    assert len(dx) == len(dz) == PANDA_PAD.rows * PANDA_PAD.cols and (dx < 0).all()
    assert np.abs(dz).max() < PANDA_PAD.height / 2


def test_protocols_by_name_and_bad_names():
    assert get_protocol("panda") is PROTOCOLS["panda"] and get_protocol(PROTOCOLS["graspnet"]).empty_thresh == 10
    with pytest.raises(ValueError, match="unknown protocol"):
        get_protocol("graspnetAPI")
    with pytest.raises(ValueError, match="contact_model"):
        Protocol("x", "panda", "soft", 0)
    with pytest.raises(ValueError, match="collision_model"):
        Protocol("x", "robotiq", "pad", 0)


def test_panda_hand_against_the_table_plane():
    """Fingertips 5 mm into the table collide; 2 mm (within the boxes' rounding allowance) do not; the
    taller hand body of a side grasp low over the table collides though its fingers clear the table."""
    R = np.stack([X[0], Y[0], np.cross(X[0], Y[0])], axis=1)[None]
    table = (np.zeros(3), np.array([0.0, 0.0, 1.0]))
    none = np.zeros((0, 3))

    def hits(tip_z: float, R=R) -> bool:
        t = (np.array([0.0, 0.0, tip_z]) - 0.02 * R[0][:, 0])[None]  # grasp point 2 cm behind the tips
        return bool(panda_box_test(none, t, R, np.array([0.06]), np.array([0.02]), table=table)[0])

    assert hits(-0.005) and not hits(-0.002) and not hits(0.01)
    side = trimesh.transformations.rotation_matrix(np.deg2rad(85.0), Y[0])[:3, :3] @ R[0]  # approach ~horizontal
    assert hits(0.012, side[None])  # fingers 2.1 cm tall clear the table, the 4.1-6.3 cm hand body does not
    assert not hits(0.04, side[None])


def test_hand_filter_drops_a_grasp_whose_hand_meets_the_table():
    """A box on a table seen from above: the top-down grasp over it keeps its hand clear; the same grasp
    lowered until the fingertips sink 1 cm into the table is dropped, and so is a side grasp whose hand body
    lies on the table. The wrapped detector's other attributes stay reachable."""
    from dyngrasp.detection.hand_filter import HandFilter
    from dyngrasp.geometry import RGBDFrame, intrinsics_from_fov, look_at
    from dyngrasp.grasps import GraspSet

    K = intrinsics_from_fov(320, 240, 60.0)
    T_world_cam = look_at([0.0, 0.0, 0.6], [0.0, 0.0, 0.0], up=[0.0, 1.0, 0.0])
    # a depth image of the table plane z = 0 with a 4 x 4 x 5 cm box at the origin, rendered by ray casting
    shift = trimesh.transformations.translation_matrix
    scene = trimesh.util.concatenate([trimesh.creation.box(extents=(0.6, 0.6, 0.02), transform=shift([0, 0, -0.01])),
                                      trimesh.creation.box(extents=(0.04, 0.04, 0.05), transform=shift([0, 0, 0.025]))])
    from dyngrasp.pointcloud import rays as pixel_rays

    rays = pixel_rays(K, (240, 320))
    dirs = rays.reshape(-1, 3) @ T_world_cam[:3, :3].T
    caster = MeshCaster(scene)
    dist, _ = caster.cast(np.repeat(T_world_cam[:3, 3][None], len(dirs), 0), dirs)
    z = (dist / np.linalg.norm(rays.reshape(-1, 3), axis=1)).reshape(240, 320)
    frame = RGBDFrame(np.zeros((240, 320, 3), np.uint8), np.where(np.isfinite(z), z, 0).astype(np.float32), K,
                      T_world_cam)
    down = np.stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]], axis=1)  # world frame
    side = trimesh.transformations.rotation_matrix(np.deg2rad(90.0), [0, 1, 0])[:3, :3] @ down
    Rcw = T_world_cam[:3, :3].T
    t_world = np.array([[0.0, 0.0, 0.045], [0.0, 0.0, 0.01], [-0.02, 0.0, 0.02]])
    R_world = np.stack([down, down, side])
    grasps = GraspSet((t_world - T_world_cam[:3, 3]) @ Rcw.T, np.einsum("ij,njk->nik", Rcw, R_world),
                      np.full(3, 0.06), 0.02, np.array([0.9, 0.8, 0.7]), frame="camera")

    class Fixed:
        name, extra = "fixed", 42

        def detect(self, frame, mask=None):
            return grasps

    hf = HandFilter(Fixed())
    assert hf.collides(frame, grasps).tolist() == [False, True, True]
    assert len(hf.detect(frame)) == 1 and hf.name == "fixed+hand" and hf.extra == 42
    with pytest.raises(TypeError):
        HandFilter(object())
