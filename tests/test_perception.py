"""The Perceiver stage on synthetic frames (no simulator): a support plane with a box on it (and a ball standing in
for the robot's hand) ray-cast analytically into the depth image of a tilted pinhole camera. The workspace mask's
foreground / workspace modes, the workspace box, the radius around a centre and the robot's own pixels; the blob;
``perceive`` with a fake detector (world-frame candidates stamped with the capture time); bad input."""

import dataclasses

import numpy as np
import pytest

from dyngrasp.depth_filter import DenoiseOptions
from dyngrasp.geometry import RGBDFrame
from dyngrasp.grasps import GraspSet
from dyngrasp.panda import STATE_SIZE, RobotState, robot_spheres
from dyngrasp.perception import (
    Blob,
    ClearanceOptions,
    MaskOptions,
    Perceiver,
    SceneLayout,
    in_spheres,
    skin_pixels,
    workspace_mask,
    world_points,
    world_ray_planes,
)
from dyngrasp.pointcloud import rays

H, W = 120, 160
K = np.array([[170.0, 0.0, 80.0], [0.0, 170.0, 60.0], [0.0, 0.0, 1.0]])
SUPPORT = 0.10  # m: the belt's top
BOX = (np.array([0.45, 0.05, SUPPORT]), np.array([0.55, 0.15, SUPPORT + 0.06]))  # the object, world m
TOP = np.array([0.50, 0.10, SUPPORT + 0.06])  # the centre of its top face
WORKSPACE = ((0.30, -0.20, SUPPORT - 0.01), (0.70, 0.20, 0.40))
LAYOUT = SceneLayout(SUPPORT, WORKSPACE)
# the arm reaching over the scene (the hand's centre at (0.59, 0, 0.36), pointing down) and turned away from it
Q_OVER = np.array([0.0, 0.2, 0.0, -2.0, 0.0, 2.2, 0.785])
Q_AWAY = np.array([2.5, 0.2, 0.0, -2.0, 0.0, 2.2, 0.785])
WIDTH = 0.04
BALL_R = 0.035  # m: inside the hand's 0.06 m spheres


def _look_at(eye, target) -> np.ndarray:
    """T_world_cam of an OpenCV camera (x right, y down, z forward) at ``eye`` looking at ``target``."""
    z = np.subtract(target, eye) / np.linalg.norm(np.subtract(target, eye))
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = eye
    return T


T_WC = _look_at([0.5, -0.30, 0.95], [0.5, 0.0, SUPPORT])


def _hand_centre() -> np.ndarray:
    c, r = robot_spheres(Q_OVER, WIDTH)
    hand = c[r == 0.06]
    return hand[len(hand) // 2]  # the middle one of the five across the hand


def _render(ball: np.ndarray | None = None, stamp: float = 1.25) -> RGBDFrame:
    """Depth (m along the optical axis) of the plane z = SUPPORT, the box and an optional ball of radius BALL_R."""
    d = rays(K, (H, W))  # camera frame, z = 1: the depth of a hit is its ray parameter
    D = d @ T_WC[:3, :3].T  # world directions
    o = T_WC[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (SUPPORT - o[2]) / D[..., 2]
        t = np.where(t > 0, t, np.inf)
        lo, hi = BOX  # slab test
        t1, t2 = (lo - o) / D, (hi - o) / D
        tn, tf = np.minimum(t1, t2).max(-1), np.maximum(t1, t2).min(-1)
        t = np.where((tn <= tf) & (tn > 0) & (tn < t), tn, t)
    if ball is not None:
        oc = o - ball
        b = D @ oc
        disc = b * b - (D * D).sum(-1) * (oc @ oc - BALL_R ** 2)
        tb = (-b - np.sqrt(np.maximum(disc, 0.0))) / (D * D).sum(-1)
        t = np.where((disc > 0) & (tb > 0) & (tb < t), tb, t)
    depth = np.where(np.isfinite(t), t, 0.0).astype(np.float32)
    return RGBDFrame(np.zeros((H, W, 3), np.uint8), depth, K, T_WC, stamp)


def _points(frame: RGBDFrame) -> np.ndarray:
    return world_points(frame)


def _on_box_top(P: np.ndarray) -> np.ndarray:
    lo, hi = BOX
    return (np.abs(P[..., 2] - hi[2]) < 1e-6) & (P[..., 0] > lo[0]) & (P[..., 0] < hi[0]) & \
        (P[..., 1] > lo[1]) & (P[..., 1] < hi[1])


def _on_support(P: np.ndarray) -> np.ndarray:
    return np.abs(P[..., 2] - SUPPORT) < 1e-6


def _in_box(P: np.ndarray, lo, hi) -> np.ndarray:
    return (P >= np.asarray(lo)).all(-1) & (P <= np.asarray(hi)).all(-1)


@pytest.fixture(scope="module")
def frame() -> RGBDFrame:
    return _render()


def test_the_synthetic_scene_sees_the_box_and_the_support(frame):
    P = _points(frame)
    assert (frame.depth > 0).all()
    assert _on_box_top(P).sum() > 300
    inside = _in_box(P, *WORKSPACE)
    assert (_on_support(P) & inside).sum() > 3000 and (~inside).sum() > 1000  # the view overlaps the box's edges


def test_foreground_keeps_the_object_and_drops_the_support(frame):
    m, blob = workspace_mask(frame, LAYOUT, Q_AWAY, WIDTH, MaskOptions(mode="foreground"))
    P = _points(frame)
    top = _on_box_top(P)
    assert m.dtype == bool and m.shape == (H, W)
    assert m[top].all()
    assert not m[_on_support(P)].any()
    assert (m & ~top).sum() < 0.5 * top.sum()  # the rest: the box's visible side face above fg_height
    assert (P[m][:, 2] > SUPPORT + 0.008).all()
    assert blob is None  # a blob needs a centre


def test_workspace_mode_keeps_the_support_too(frame):
    m, _ = workspace_mask(frame, LAYOUT, Q_AWAY, WIDTH, MaskOptions(mode="workspace"))
    P = _points(frame)
    inside = _in_box(P, *WORKSPACE)
    assert m[_on_box_top(P)].all()
    assert m[_on_support(P) & inside].all()
    np.testing.assert_array_equal(m, inside)  # nothing else is dropped: the robot is turned away


def test_pixels_outside_the_workspace_box_are_dropped(frame):
    P = _points(frame)
    narrow = SceneLayout(SUPPORT, ((0.30, -0.20, SUPPORT - 0.01), (0.50, 0.0, 0.40)))  # the box object is outside
    m, _ = workspace_mask(frame, narrow, Q_AWAY, WIDTH, MaskOptions(mode="workspace"))
    assert not m[_on_box_top(P)].any()
    np.testing.assert_array_equal(m, _in_box(P, *narrow.workspace))
    low = SceneLayout(SUPPORT, ((0.30, -0.20, SUPPORT - 0.01), (0.70, 0.20, SUPPORT + 0.03)))  # below the box top
    m, _ = workspace_mask(frame, low, Q_AWAY, WIDTH, MaskOptions(mode="foreground"))
    assert not m[_on_box_top(P)].any()


def test_no_support_no_height_test(frame):
    """The handover has nothing below: foreground mode then keeps everything in the box (and no blob height
    test either)."""
    free = SceneLayout(None, WORKSPACE)
    m, blob = workspace_mask(frame, free, Q_AWAY, WIDTH, MaskOptions(mode="foreground"), centre=TOP)
    P = _points(frame)
    near = _in_box(P, *WORKSPACE) & (np.linalg.norm(P[..., :2] - TOP[:2], axis=-1) < 0.08)
    np.testing.assert_array_equal(m, near)
    assert blob is not None and blob.count == int(near.sum())


def test_radius_around_the_centre_and_the_blob(frame):
    opts = MaskOptions(mode="workspace", track_radius=0.05)
    m, blob = workspace_mask(frame, LAYOUT, Q_AWAY, WIDTH, opts, centre=TOP + [0.0, 0.0, 0.3])  # height ignored
    P = _points(frame)
    r = np.linalg.norm(P[..., :2] - TOP[:2], axis=-1)
    np.testing.assert_array_equal(m, _in_box(P, *WORKSPACE) & (r < 0.05))
    top = _on_box_top(P)  # 0.1 m square: its corners lie 0.071 m from its centre, outside the radius
    assert (top & (r < 0.05)).sum() > 200 and m[top & (r < 0.05)].all()
    assert (top & (r >= 0.05)).sum() > 10 and not m[top & (r >= 0.05)].any()
    # the blob: the kept points above the support (the box's top and visible side), whatever the mode
    above = m & (P[..., 2] > SUPPORT + 0.008)
    assert isinstance(blob, Blob) and blob.count == int(above.sum())
    np.testing.assert_allclose(blob.centroid, P[above].mean(0))
    assert np.linalg.norm(blob.centroid[:2] - TOP[:2]) < 0.02 and SUPPORT + 0.03 < blob.centroid[2] < TOP[2] + 1e-6
    far, none = workspace_mask(frame, LAYOUT, Q_AWAY, WIDTH, opts, centre=np.array([0.35, -0.15, 0.2]))
    assert far.sum() > 0 and none is None  # only support there: no blob


def test_robot_pixels_are_dropped():
    ball = _hand_centre()
    assert _in_box(ball[None], *WORKSPACE).all()
    frame = _render(ball)
    P = _points(frame)
    on_ball = np.abs(np.linalg.norm(P - ball, axis=-1) - BALL_R) < 1e-6
    assert on_ball.sum() > 100
    opts = MaskOptions(mode="workspace")
    away, _ = workspace_mask(frame, LAYOUT, Q_AWAY, WIDTH, opts)
    over, _ = workspace_mask(frame, LAYOUT, Q_OVER, WIDTH, opts)
    assert away[on_ball].all()  # the robot is elsewhere: the ball is an object like any other
    assert not over[on_ball].any()  # the hand is there: its pixels are the robot's own
    assert over[_on_box_top(P)].all()  # the object beside the hand stays
    c, r = robot_spheres(Q_OVER, WIDTH)
    robot = (np.linalg.norm(P[:, :, None, :] - c, axis=-1) < r).any(-1)
    np.testing.assert_array_equal(over, away & ~robot)
    # smaller spheres (the options' radii) keep the ball
    small = MaskOptions(mode="workspace", link_radius=0.01, hand_radius=0.01, finger_radius=0.01)
    tight, _ = workspace_mask(frame, LAYOUT, Q_OVER, WIDTH, small)
    assert tight[on_ball].mean() > 0.5


def test_region_and_cached_rays_give_the_same_mask(frame):
    opts = MaskOptions(mode="foreground")
    m, _ = workspace_mask(frame, LAYOUT, Q_AWAY, WIDTH, opts)
    m2, _ = workspace_mask(frame, LAYOUT, Q_AWAY, WIDTH, opts, pixel_rays=rays(K, (H, W)))
    np.testing.assert_array_equal(m, m2)
    region = np.zeros((H, W), bool)
    region[:, : W // 2] = True
    m3, _ = workspace_mask(frame, LAYOUT, Q_AWAY, WIDTH, opts, region=region)
    np.testing.assert_array_equal(m3, m & region)


# ---------------------------------------------------------------------- Perceiver
class FakeDetector:
    """One grasp at the box top's centre, approaching along the camera's optical axis; records its input."""

    def __init__(self, frame_name: str = "camera") -> None:
        self.calls: list[tuple[RGBDFrame, np.ndarray]] = []
        self.frame_name = frame_name

    def detect(self, frame: RGBDFrame, mask: np.ndarray | None = None) -> GraspSet:
        self.calls.append((frame, mask))
        T_cw = np.linalg.inv(frame.T_world_cam)
        t = T_cw[:3, :3] @ TOP + T_cw[:3, 3]
        return GraspSet(t[None], np.eye(3)[None], [0.05], [0.02], [0.9], [7], frame=self.frame_name)


def _state(q: np.ndarray = Q_AWAY, width: float = WIDTH) -> RobotState:
    r = np.zeros(STATE_SIZE)
    r[:7] = q
    r[21] = width
    return RobotState.from_obs(r)


def test_perceive_returns_world_candidates_stamped_with_the_capture_time(frame):
    det = FakeDetector()
    perceiver = Perceiver(det, LAYOUT, MaskOptions(mode="foreground"))
    p = perceiver.perceive(frame, _state(), centre=TOP)
    assert p.detected and len(det.calls) == 1
    seen_frame, seen_mask = det.calls[0]
    assert seen_frame is frame
    expected, blob = workspace_mask(frame, LAYOUT, Q_AWAY, WIDTH, MaskOptions(mode="foreground"), centre=TOP)
    np.testing.assert_array_equal(seen_mask, expected)
    np.testing.assert_array_equal(p.mask, expected)
    assert p.blob is not None and p.blob.count == blob.count
    assert p.stamp == 1.25 and p.grasps.frame == "world" and len(p.grasps) == 1
    (c,) = p.candidates
    assert c.stamp == 1.25  # the frame's capture time, not the time it was processed
    np.testing.assert_allclose(c.position, TOP, atol=1e-9)
    np.testing.assert_allclose(c.rotation, T_WC[:3, :3], atol=1e-9)  # approach = the optical axis
    assert (c.width, c.score, c.depth, c.object_id) == (0.05, 0.9, 0.02, 7)
    np.testing.assert_allclose(p.grasps.translations[0], c.position)


def test_perceive_skips_the_detector_on_a_small_mask(frame):
    det = FakeDetector()
    p = Perceiver(det, LAYOUT, MaskOptions(mode="foreground")).perceive(frame, _state(), min_pixels=H * W + 1)
    assert not p.detected and det.calls == []
    assert len(p.grasps) == 0 and p.grasps.frame == "world" and p.candidates == ()
    assert p.mask.sum() > 0 and p.stamp == 1.25


def test_perceive_caches_the_rays_per_intrinsics(frame):
    perceiver = Perceiver(FakeDetector(), LAYOUT)
    r1 = perceiver.pixel_rays(frame)
    assert perceiver.pixel_rays(_render(stamp=2.0)) is r1
    np.testing.assert_array_equal(r1, rays(K, (H, W)))
    K2 = K.copy()
    K2[0, 0] = 150.0
    other = RGBDFrame(frame.rgb, frame.depth, K2, T_WC, 3.0)
    np.testing.assert_array_equal(perceiver.pixel_rays(other), rays(K2, (H, W)))


# ---------------------------------------------------------------------- bad input
@pytest.mark.parametrize("support, box, match", [
    (0.1, ((0.7, -0.2, 0.0), (0.3, 0.2, 0.4)), "lo .* must be <= hi"),
    (0.1, ((0.3, -0.2), (0.7, 0.2)), "workspace lo must have shape \\(3,\\)"),
    (0.1, ((0.3, -0.2, np.nan), (0.7, 0.2, 0.4)), "must be finite"),
    (0.1, (0.3, -0.2, 0.0), "pair of \\(3,\\) corners"),
    (float("nan"), WORKSPACE, "support_height must be a finite height"),
    ("table", WORKSPACE, "support_height must be a finite height"),
])
def test_bad_layouts_raise(support, box, match):
    with pytest.raises(ValueError, match=match):
        SceneLayout(support, box)


def test_layout_is_read_only():
    with pytest.raises(ValueError, match="read-only"):
        LAYOUT.workspace[0][0] = 1.0
    assert LAYOUT.lo.tolist() == list(WORKSPACE[0]) and LAYOUT.hi.tolist() == list(WORKSPACE[1])


@pytest.mark.parametrize("kwargs, match", [
    ({"mode": "everything"}, "mode must be one of foreground, workspace"),
    ({"fg_height": -0.01}, "fg_height must be a number in \\[0.0, 0.05\\]"),
    ({"track_radius": 2.0}, "track_radius must be a number in"),
    ({"link_radius": "big"}, "link_radius must be a number"),
])
def test_bad_mask_options_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MaskOptions(**kwargs)


@pytest.mark.parametrize("kwargs, error, match", [
    ({"region": np.ones((H, W + 1), bool)}, ValueError, "region must be a bool mask of the depth image's shape"),
    ({"region": np.ones((H, W), np.uint8)}, ValueError, "region must be a bool mask"),
    ({"centre": np.array([0.5, 0.1])}, ValueError, "mask centre .* must have shape \\(3,\\)"),
    ({"centre": np.array([0.5, np.inf, 0.1])}, ValueError, "mask centre .* must be finite"),
    ({"robot_q": np.zeros(6)}, ValueError, "robot_q .* must have shape \\(7,\\)"),
    ({"gripper_width": -0.01}, ValueError, "gripper_width must be a finite opening"),
    ({"pixel_rays": np.ones((H, W))}, ValueError, "pixel rays must have shape"),
    ({"layout": WORKSPACE}, TypeError, "layout must be a SceneLayout"),
    ({"options": {"mode": "foreground"}}, TypeError, "options must be MaskOptions"),
    ({"frame": np.zeros((H, W))}, TypeError, "frame must be a dyngrasp.geometry.RGBDFrame"),
])
def test_bad_mask_input_raises(frame, kwargs, error, match):
    args = {"frame": frame, "layout": LAYOUT, "robot_q": Q_AWAY, "gripper_width": WIDTH, "options": MaskOptions()}
    args.update(kwargs)
    with pytest.raises(error, match=match):
        workspace_mask(**args)


def test_bad_perceiver_input_raises(frame):
    with pytest.raises(TypeError, match="detect\\(frame, mask\\) method"):
        Perceiver(object(), LAYOUT)
    with pytest.raises(TypeError, match="layout must be a SceneLayout"):
        Perceiver(FakeDetector(), WORKSPACE)
    p = Perceiver(FakeDetector(), LAYOUT)
    with pytest.raises(TypeError, match="robot_state must be a dyngrasp.panda.RobotState"):
        p.perceive(frame, Q_AWAY)
    with pytest.raises(ValueError, match="min_pixels must be an integer >= 0"):
        p.perceive(frame, _state(), min_pixels=-1)
    with pytest.raises(ValueError, match="region must be a bool mask"):
        p.perceive(frame, _state(), region=np.ones((H // 2, W), bool))
    with pytest.raises(ValueError, match="camera-frame grasps, got frame 'world'"):
        Perceiver(FakeDetector("world"), LAYOUT).perceive(frame, _state())


# ---------------------------------------------------------------------- clearance test
# a flat obstacle patch (a shelf, a giver's palm: anything above the support) hangs 0.18 m above grasp A's
# fingertips: clear of the hand at the grasp (its body ends 0.138 m behind the tips) but inside the approach
# corridor (the hand 0.06 and 0.10 m further back); grasp B, elsewhere, has nothing above it
PATCH = (np.array([0.38, -0.12]), np.array([0.46, -0.04]), SUPPORT + 0.20)  # (x, y) lo, hi, height (world m)
GRASP_A = np.array([0.42, -0.08, SUPPORT + 0.02])
GRASP_B = np.array([0.60, 0.10, SUPPORT + 0.02])
DOWN = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # approach -z, closing +y (world)


def _render_patch(patch=PATCH, stamp: float = 2.5) -> RGBDFrame:
    """Depth of the plane z = SUPPORT and a horizontal ``patch`` ((x, y) lo, hi, height) above it (nothing else)."""
    D = rays(K, (H, W)) @ T_WC[:3, :3].T
    o = T_WC[:3, 3]
    (lo, hi, z) = patch
    t = (SUPPORT - o[2]) / D[..., 2]
    tp = (z - o[2]) / D[..., 2]
    hit = o[:2] + tp[..., None] * D[..., :2]
    on = (tp > 0) & (hit >= lo).all(-1) & (hit <= hi).all(-1)
    depth = np.where(on, tp, np.where(t > 0, t, 0.0)).astype(np.float32)
    return RGBDFrame(np.zeros((H, W, 3), np.uint8), depth, K, T_WC, stamp)


class TwoGraspDetector:
    """Grasps A (under the patch, score ``score_a``) and B (clear, 0.5), top-down, in the camera frame."""

    def __init__(self, score_a: float = 0.9) -> None:
        self.score_a = score_a

    def detect(self, frame: RGBDFrame, mask: np.ndarray | None = None) -> GraspSet:
        T_cw = np.linalg.inv(frame.T_world_cam)
        t = np.stack([GRASP_A, GRASP_B]) @ T_cw[:3, :3].T + T_cw[:3, 3]
        R = np.stack([T_cw[:3, :3] @ DOWN] * 2)
        return GraspSet(t, R, [0.05, 0.05], [0.0, 0.0], [self.score_a, 0.5], [1, 2])


@pytest.fixture(scope="module")
def patch_frame() -> RGBDFrame:
    return _render_patch()


def test_the_patch_scene_sees_the_patch_in_the_workspace(patch_frame):
    P = _points(patch_frame)
    lo, hi, z = PATCH
    on = (np.abs(P[..., 2] - z) < 1e-6) & (P[..., :2] >= lo).all(-1) & (P[..., :2] <= hi).all(-1)
    assert on.sum() > 200 and _in_box(P[on], *WORKSPACE).all()
    assert (on | _on_support(P)).all()  # nothing else
    # the patch is above the grasp A only: farther than the hand reaches from B
    assert np.abs(P[on][:, :2] - GRASP_B[:2]).min(0)[0] > 0.1


@pytest.mark.parametrize("kwargs, match", [
    ({"corridor": ()}, "corridor must be offsets >= 0"),
    ({"corridor": (0.0, -0.03)}, "corridor must be offsets >= 0"),
    ({"corridor": (0.0, float("nan"))}, "corridor must be offsets >= 0"),
    ({"corridor": (float("inf"),)}, "corridor must be offsets >= 0"),
    ({"voxel": 0.0}, r"voxel must be in \[0.001, 0.05\] m"),
    ({"voxel": 0.2}, r"voxel must be in \[0.001, 0.05\] m"),
    ({"voxel": float("nan")}, r"voxel must be in \[0.001, 0.05\] m"),
    ({"max_tested": 0}, "max_tested must be an int >= 1"),
    ({"max_tested": 2.5}, "max_tested must be an int >= 1"),
    ({"max_tested": True}, "max_tested must be an int >= 1"),
])
def test_bad_clearance_options_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ClearanceOptions(**kwargs)


def test_clearance_options_are_normalised():
    c = ClearanceOptions(corridor=[0, 0.05])
    assert c.corridor == (0.0, 0.05) and all(isinstance(x, float) for x in c.corridor)
    assert ClearanceOptions().corridor == (0.0, 0.03, 0.06, 0.10)
    with pytest.raises(TypeError, match="clearance must be ClearanceOptions or None"):
        Perceiver(FakeDetector(), LAYOUT, clearance={"margin": 0.01})


@pytest.mark.parametrize("margin", [-0.01, float("nan"), 0.5])
def test_bad_clearance_margin_raises(margin):
    with pytest.raises(ValueError, match="margin"):
        ClearanceOptions(margin=margin)


def test_clearance_drops_the_grasp_whose_approach_corridor_holds_observed_points(patch_frame):
    perceiver = Perceiver(TwoGraspDetector(), LAYOUT, MaskOptions(mode="workspace"), clearance=ClearanceOptions())
    p = perceiver.perceive(patch_frame, _state())
    assert p.detected and perceiver.rejected == 1
    assert len(p.grasps) == 1 and p.grasps.frame == "world"
    np.testing.assert_allclose(p.grasps.translations[0], GRASP_B, atol=1e-9)
    (c,) = p.candidates
    assert c.object_id == 2 and c.stamp == 2.5 and c.score == 0.5
    np.testing.assert_allclose(c.rotation, DOWN, atol=1e-9)
    perceiver.perceive(patch_frame, _state())
    assert perceiver.rejected == 2  # counted over the Perceiver's life
    # without the test both are kept, best first
    plain = Perceiver(TwoGraspDetector(), LAYOUT, MaskOptions(mode="workspace"))
    q = plain.perceive(patch_frame, _state())
    assert len(q.grasps) == 2 and plain.rejected == 0
    np.testing.assert_allclose(q.grasps.translations, [GRASP_A, GRASP_B], atol=1e-9)
    assert [c.object_id for c in q.candidates] == [1, 2]


def test_clearance_without_the_corridor_keeps_a_grasp_clear_at_its_pose(patch_frame):
    """The patch is 0.18 m behind A's fingertips: the hand at the grasp (to 0.138 m) misses it, the hand 0.06 or
    0.10 m further back along the approach does not."""
    for corridor, kept in [((0.0,), [1, 2]), ((0.0, 0.03), [1, 2]), ((0.06,), [2]), ((0.10,), [2])]:
        perceiver = Perceiver(TwoGraspDetector(), LAYOUT, clearance=ClearanceOptions(corridor=corridor))
        p = perceiver.perceive(patch_frame, _state())
        assert [c.object_id for c in p.candidates] == kept, corridor
        assert perceiver.rejected == 2 - len(kept)


def test_clearance_drops_a_grasp_whose_open_hand_holds_observed_points():
    """A patch 3 cm above A's fingertips lies across the fully opened fingers (and the margin beside them)."""
    frame = _render_patch((np.array([0.36, -0.18]), np.array([0.48, 0.02]), GRASP_A[2] + 0.03))
    perceiver = Perceiver(TwoGraspDetector(), LAYOUT, clearance=ClearanceOptions(corridor=(0.0,)))
    assert [c.object_id for c in perceiver.perceive(frame, _state()).candidates] == [2]
    assert perceiver.rejected == 1


def test_clearance_tests_only_the_best_scored_grasps(patch_frame):
    # A is best: only it is tested (and dropped), B is not kept either
    perceiver = Perceiver(TwoGraspDetector(0.9), LAYOUT, clearance=ClearanceOptions(max_tested=1))
    p = perceiver.perceive(patch_frame, _state())
    assert len(p.grasps) == 0 and p.candidates == () and perceiver.rejected == 1
    # B is best: it alone is tested and kept
    perceiver = Perceiver(TwoGraspDetector(0.1), LAYOUT, clearance=ClearanceOptions(max_tested=1))
    p = perceiver.perceive(patch_frame, _state())
    assert [c.object_id for c in p.candidates] == [2] and perceiver.rejected == 0


def test_clearance_ignores_the_support_and_the_robot():
    """The support (below the foreground height) never blocks a grasp; a ball where the hand is blocks B's
    corridor as an object would, but not when it is the robot's own hand (those points are not obstacles)."""
    box_scene = _render(stamp=2.5)  # support + the box, which is far from A and B
    perceiver = Perceiver(TwoGraspDetector(), LAYOUT, clearance=ClearanceOptions())
    assert [c.object_id for c in perceiver.perceive(box_scene, _state()).candidates] == [1, 2]
    assert perceiver.rejected == 0
    with_ball = _render(_hand_centre(), stamp=2.5)  # the ball above B, in its approach corridor
    perceiver = Perceiver(TwoGraspDetector(), LAYOUT, clearance=ClearanceOptions())
    assert [c.object_id for c in perceiver.perceive(with_ball, _state(Q_AWAY)).candidates] == [1]
    assert perceiver.rejected == 1
    assert [c.object_id for c in perceiver.perceive(with_ball, _state(Q_OVER)).candidates] == [1, 2]
    assert perceiver.rejected == 1


def _mask_by_definition(frame: RGBDFrame, layout: SceneLayout, q: np.ndarray, options: MaskOptions,
                        centre: np.ndarray | None = None) -> np.ndarray:
    """The workspace mask as the module docstring defines it, on the (H, W, 3) world points, sphere by sphere."""
    P = world_points(frame)
    lo, hi = layout.workspace
    m = (frame.depth > 0) & (P >= lo).all(-1) & (P <= hi).all(-1)
    if options.mode == "foreground":
        m &= P[..., 2] > layout.support_height + options.fg_height
    if centre is not None:
        m &= np.linalg.norm(P[..., :2] - centre[:2], axis=-1) < options.track_radius
    c, r = robot_spheres(q, WIDTH, link_radius=options.link_radius, hand_radius=options.hand_radius,
                         finger_radius=options.finger_radius)
    for ci, ri in zip(c, r, strict=True):
        m &= ((P - ci) ** 2).sum(-1) >= ri * ri
    return m


@pytest.mark.parametrize("mode", ["foreground", "workspace"])
@pytest.mark.parametrize("centre", [None, TOP])
def test_the_per_axis_mask_is_the_defined_mask(mode, centre):
    """The fast path (one contiguous plane per world axis, squared distances by a matrix product) keeps exactly
    the pixels of the definition, with the robot's hand in view and with cached planes passed in."""
    frame = _render(_hand_centre())
    opts = MaskOptions(mode=mode)
    want = _mask_by_definition(frame, LAYOUT, Q_OVER, opts, centre)
    got, _ = workspace_mask(frame, LAYOUT, Q_OVER, WIDTH, opts, centre)
    assert want.sum() > 50 and (got == want).all()
    planes = world_ray_planes(frame)
    got2, _ = workspace_mask(frame, LAYOUT, Q_OVER, WIDTH, opts, centre, planes=planes)
    assert (got2 == want).all()
    with pytest.raises(ValueError, match="planes must be the frame's world_ray_planes"):
        workspace_mask(frame, LAYOUT, Q_OVER, WIDTH, opts, planes=planes[:, :10])


def test_in_spheres_matches_the_pairwise_distances():
    rng = np.random.default_rng(3)
    pts, c, r = rng.uniform(-1, 1, (500, 3)), rng.uniform(-1, 1, (20, 3)), rng.uniform(0.05, 0.4, 20)
    want = (np.linalg.norm(pts[:, None] - c[None], axis=-1) < r).any(1)
    assert 50 < want.sum() < 450 and (in_spheres(pts, c, r) == want).all()
    assert in_spheres(np.zeros((0, 3)), c, r).shape == (0,) and not in_spheres(pts, c[:0], r[:0]).any()


def test_denoising_keeps_a_clear_grasp_clear_under_depth_noise(patch_frame):
    """1 cm of depth noise scatters the support's points over B's fingers: without the filter the clearance test
    drops the clear grasp B too; with it (the default: the noise is estimated, then filtered) B is kept."""
    rng = np.random.default_rng(0)
    d = patch_frame.depth
    noisy = dataclasses.replace(patch_frame, depth=np.where(d > 0, d + rng.normal(0, 0.01, d.shape), 0))
    raw = Perceiver(TwoGraspDetector(), LAYOUT, clearance=ClearanceOptions(), denoise=DenoiseOptions("never"))
    assert raw.perceive(noisy, _state()).candidates == () and raw.rejected == 2
    assert raw.denoised == 0 and raw.depth_noise == 0.0
    filt = Perceiver(TwoGraspDetector(), LAYOUT, clearance=ClearanceOptions(), denoise=DenoiseOptions())
    assert [c.object_id for c in filt.perceive(noisy, _state()).candidates] == [2]
    assert filt.denoised == 1 and abs(filt.depth_noise - 0.01) < 0.0015
    # clean depth is estimated as noise-free and left alone
    clean = Perceiver(TwoGraspDetector(), LAYOUT, clearance=ClearanceOptions(), denoise=DenoiseOptions())
    assert [c.object_id for c in clean.perceive(patch_frame, _state()).candidates] == [2]
    assert clean.denoised == 0 and clean.depth_noise < 1e-4


@pytest.mark.parametrize("kwargs, match", [
    ({"mode": "on"}, "mode must be 'auto' or 'never'"),
    ({"floor": -0.001}, r"floor must be a number in \[0, 0.1\] m"),
    ({"floor": True}, r"floor must be a number in \[0, 0.1\] m"),
])
def test_bad_denoise_options_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DenoiseOptions(**kwargs)
    with pytest.raises(TypeError, match="denoise must be DenoiseOptions or None"):
        Perceiver(FakeDetector(), LAYOUT, denoise="auto")


def test_skin_pixels_follow_the_ycrcb_rule():
    rgb = np.array([[[217, 173, 140], [180, 160, 20], [30, 60, 200], [120, 90, 75]]], np.uint8)
    # the giver's hand and a shaded skin tone are skin; a yellow and a blue object are not
    assert skin_pixels(rgb, grow=0).tolist() == [[True, False, False, True]]
    assert skin_pixels(rgb, grow=1).all()  # grown by a pixel, the skin takes its neighbours
    with pytest.raises(ValueError, match="uint8"):
        skin_pixels(rgb.astype(float))


def test_exclude_skin_hides_a_hand_from_the_detector_only():
    """Skin-coloured box pixels leave the detector's mask; the rest of it stays."""
    frame = _render(stamp=2.5)
    P = _points(frame)
    top = _on_box_top(P)
    rgb = np.full((H, W, 3), 40, np.uint8)
    rgb[top] = (217, 173, 140)
    frame = dataclasses.replace(frame, rgb=rgb)
    det = FakeDetector()
    plain = Perceiver(FakeDetector(), LAYOUT, MaskOptions(mode="foreground")).perceive(frame, _state())
    p = Perceiver(det, LAYOUT, MaskOptions(mode="foreground"), exclude_skin=True).perceive(frame, _state())
    assert plain.mask[top].all() and not p.mask[top].any()
    assert p.mask.sum() > 30 and (p.mask <= plain.mask).all()  # the box's sides stay


def test_skin_pixels_stay_obstacles_to_the_clearance_test(patch_frame):
    skin = dataclasses.replace(patch_frame, rgb=np.full((H, W, 3), (217, 173, 140), np.uint8))  # all skin
    perceiver = Perceiver(TwoGraspDetector(), LAYOUT, MaskOptions(mode="workspace"), clearance=ClearanceOptions(),
                          exclude_skin=True)
    perceiver.perceive(skin, _state())
    assert perceiver.rejected == 0  # nothing left to detect in: the detector is not called, nothing tested
    perceiver = Perceiver(TwoGraspDetector(), LAYOUT, MaskOptions(mode="workspace"), clearance=ClearanceOptions(),
                          exclude_skin=True)
    half = patch_frame.rgb.copy()
    P = _points(patch_frame)
    lo, hi, z = PATCH
    on = (np.abs(P[..., 2] - z) < 1e-6)
    half[on] = (217, 173, 140)  # only the patch over A is skin: A is still rejected by it
    p = perceiver.perceive(dataclasses.replace(patch_frame, rgb=half), _state())
    assert [c.object_id for c in p.candidates] == [2] and perceiver.rejected == 1
