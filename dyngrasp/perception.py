"""Perceiver: one RGB-D frame in, world-frame grasp candidates with their capture time out (simulator-free).

    from dyngrasp.perception import MaskOptions, Perceiver, SceneLayout
    layout = SceneLayout(support_height=0.1, workspace=((0.3, -0.2, 0.09), (0.7, 0.2, 0.4)))
    perceiver = Perceiver(detector, layout, MaskOptions(mode="foreground"))
    p = perceiver.perceive(frame, RobotState.from_obs(obs["robot"]), centre=predicted_grasp_position)
    tracks = tracker.update(p.candidates, p.stamp)      # p.grasps: the same grasps as a world-frame GraspSet

Units: metres, seconds; the world frame has z up with the robot base at the origin, the camera frame is OpenCV's
(x right, y down, z forward). A frame is a :class:`~dyngrasp.geometry.RGBDFrame` (depth in m, 0 = no reading;
``stamp``: its capture time, s); the robot state is a :class:`~dyngrasp.panda.RobotState`. Nothing here reads an
env: a frame, the robot state and the scene's public layout are all it takes, so it runs on a real camera too.

The *workspace mask* (:func:`workspace_mask`) keeps a pixel when it has a depth reading and its world point
(:func:`dyngrasp.pointcloud.rays`, the one pixel convention) lies inside the layout's workspace box; in
``foreground`` mode it must also lie more than ``fg_height`` above the support (none: no height test); with a
``centre`` it must lie within ``track_radius`` of it horizontally; and the robot's own pixels (world points
inside :func:`dyngrasp.panda.robot_spheres` at the observed joint angles and opening) are dropped. ``foreground``
suits detectors that sample patch centres inside the mask (RNGNet: only the objects' pixels); ``workspace``
suits those that fit the support plane and test collisions on the masked cloud (the heuristic: the support stays
in). The *blob* is what the mask sees of the object near ``centre``: the centroid (world, m) and count of the
kept points more than ``fg_height`` above the support (in either mode), None without a centre or such points.

:class:`Perceiver` runs the mask, then, when at least ``min_pixels`` pixels are kept, ``detector.detect(frame,
mask)`` (any :class:`~dyngrasp.detection.base.GraspDetector`), and returns a :class:`Perception`: the grasps in
the world frame, as a ``GraspSet`` and as :class:`~dyngrasp.tracking.Candidate` s stamped with ``frame.stamp``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, fields
from typing import Literal, NamedTuple

import numpy as np

from .depth_filter import DenoiseOptions, filter_frame_depth
from .detection.base import GraspDetector
from .geometry import RGBDFrame
from .grasps import GraspSet
from .panda import RobotState, robot_spheres
from .pointcloud import rays
from .tracking import Candidate, candidates_from_grasps
from .validation import finite_vector, workspace_box

__all__ = ["SceneLayout", "SceneDescription", "MaskOptions", "ClearanceOptions", "Blob", "Perception", "Perceiver",
           "workspace_mask", "world_points"]

MASK_MODES = ("foreground", "workspace")


@dataclass(frozen=True)
class SceneLayout:
    """What a policy may know of a scene's layout (world frame, m): ``support_height``, the top of the table or
    belt the objects rest on (None: nothing below, as in the handover), and the ``workspace`` box ``(lo, hi)``
    (two (3,) corners, lo <= hi on every axis) the objects are looked for in. Checked on construction
    (``ValueError``); the corners are stored as read-only float64 arrays."""

    support_height: float | None
    workspace: tuple[np.ndarray, np.ndarray]

    def __post_init__(self) -> None:
        if self.support_height is not None:
            h = self.support_height
            if isinstance(h, bool) or not isinstance(h, (int, float, np.floating, np.integer)) \
                    or not math.isfinite(float(h)):
                raise ValueError(f"SceneLayout.support_height must be a finite height (m) or None, got {h!r}")
            object.__setattr__(self, "support_height", float(h))
        lo, hi = workspace_box(self.workspace)
        lo.setflags(write=False)
        hi.setflags(write=False)
        object.__setattr__(self, "workspace", (lo, hi))

    @property
    def lo(self) -> np.ndarray:
        """(3,) the workspace box's low corner (world, m)."""
        return self.workspace[0]

    @property
    def hi(self) -> np.ndarray:
        """(3,) the workspace box's high corner (world, m)."""
        return self.workspace[1]


@dataclass(frozen=True)
class SceneDescription:
    """Everything a policy may know of a scene besides its observations and ``frame(obs)`` (the K, pose and stamp
    of the observation's camera frame): what ``GraspEnv.scene_description(margin, max_height)`` returns, and what a
    real robot's setup would give. Simulator-free; checked on construction (``ValueError``).

    ``scene``: the scene's name (``clutter``, ``conveyor``, ``handover``); ``layout``: its :class:`SceneLayout`
    (support height and workspace box, grown by ``margin`` m and topped ``max_height`` m above the support as the
    scene allows, see ``GraspEnv.scene_description``); ``margin`` and ``max_height``: those two values (m);
    ``control_dt``: seconds per ``step``; ``max_linear_speed`` (m/s) and ``max_angular_speed`` (rad/s): the
    end-effector twist an action of 1 commands; ``control_mode`` (``ee_twist`` or ``joint_velocity``) and
    ``obs_mode`` (``rgbd`` or ``state``); ``camera_K``: the camera's 3x3 intrinsics (read-only float64)."""

    scene: str
    layout: SceneLayout
    margin: float
    max_height: float
    control_dt: float
    max_linear_speed: float
    max_angular_speed: float
    control_mode: str
    obs_mode: str
    camera_K: np.ndarray

    def __post_init__(self) -> None:
        if not isinstance(self.layout, SceneLayout):
            raise ValueError(f"SceneDescription.layout must be a SceneLayout, got {type(self.layout).__name__}")
        for name in ("margin", "max_height", "control_dt", "max_linear_speed", "max_angular_speed"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) \
                    or not math.isfinite(float(v)) or float(v) < 0.0:
                raise ValueError(f"SceneDescription.{name} must be a finite number >= 0, got {v!r}")
            object.__setattr__(self, name, float(v))
        if self.control_dt <= 0.0:
            raise ValueError(f"SceneDescription.control_dt must be > 0 s, got {self.control_dt!r}")
        K = np.array(self.camera_K, dtype=np.float64)
        if K.shape != (3, 3) or not np.isfinite(K).all():
            raise ValueError(f"SceneDescription.camera_K must be a finite 3x3 matrix, got shape {K.shape}")
        K.setflags(write=False)
        object.__setattr__(self, "camera_K", K)


@dataclass(frozen=True)
class MaskOptions:
    """How :func:`workspace_mask` selects pixels (see the module docstring). ``mode``: ``foreground`` (only
    points ``fg_height`` above the support) or ``workspace`` (the support stays in); ``fg_height`` and
    ``track_radius`` (horizontal, around ``centre``) in m; ``link_radius``, ``hand_radius``, ``finger_radius``:
    the radii (m) of :func:`dyngrasp.panda.robot_spheres` whose points are the robot's own. Out-of-range values
    raise ``ValueError``."""

    mode: Literal["foreground", "workspace"] = field(default="workspace", metadata={"choices": MASK_MODES})
    fg_height: float = field(default=0.008, metadata={"range": (0.0, 0.05), "help": "m above the support"})
    track_radius: float = field(default=0.08, metadata={"range": (0.03, 0.3), "help": "m, horizontal"})
    link_radius: float = field(default=0.12, metadata={"range": (0.0, 0.5), "help": "m, arm's link spheres"})
    hand_radius: float = field(default=0.06, metadata={"range": (0.0, 0.5), "help": "m, hand's spheres"})
    finger_radius: float = field(default=0.03, metadata={"range": (0.0, 0.5), "help": "m, fingers' spheres"})

    def __post_init__(self) -> None:
        if self.mode not in MASK_MODES:
            raise ValueError(f"MaskOptions.mode must be one of {', '.join(MASK_MODES)}, got {self.mode!r}")
        for f in fields(self):
            lo_hi = f.metadata.get("range")
            if lo_hi is None:
                continue
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo_hi[0] <= v <= lo_hi[1]:
                raise ValueError(f"MaskOptions.{f.name} must be a number in [{lo_hi[0]}, {lo_hi[1]}] (m), got {v!r}")
            object.__setattr__(self, f.name, float(v))


@dataclass(frozen=True)
class ClearanceOptions:
    """The Perceiver's test of each grasp against what the camera sees (:meth:`Perceiver.perceive`): the Panda
    hand's boxes (:func:`dyngrasp.panda_hand.panda_box_test`: the two fingers, opened fully as the hand comes
    down, and the hand body) must hold none of the observed points, at the grasp and at each ``corridor`` offset
    (m) back along the approach. The observed points are the foreground of the whole workspace (every object,
    a giver's hand and arm; not the support, whose clearance is the controller's floor; not the robot), thinned
    to one per ``voxel`` (m) cube; the fingers keep ``margin`` (m) from them along the closing axis (the test is
    repeated with the grasp shifted by +-margin along it). Only the ``max_tested`` best-scored grasps are tested
    (and kept). Unlike :class:`dyngrasp.detection.HandFilter` (one frame, the whole cloud, the grasp pose only), it
    leaves out the robot's own pixels and tests the path the hand comes down."""

    corridor: tuple[float, ...] = (0.0, 0.03, 0.06, 0.10)
    margin: float = field(default=0.015, metadata={"range": (0.0, 0.1), "help": "m"})
    voxel: float = field(default=0.006, metadata={"range": (0.001, 0.05), "help": "m"})
    max_tested: int = field(default=48, metadata={"range": (1, 10_000)})

    def __post_init__(self) -> None:
        c = tuple(float(x) for x in self.corridor)
        if not c or any(not math.isfinite(x) or x < 0 for x in c):
            raise ValueError(f"ClearanceOptions.corridor must be offsets >= 0 (m), got {self.corridor!r}")
        object.__setattr__(self, "corridor", c)
        m = self.margin
        if isinstance(m, bool) or not isinstance(m, (int, float)) or not 0.0 <= m <= 0.1:
            raise ValueError(f"ClearanceOptions.margin must be a number in [0, 0.1] m, got {m!r}")
        object.__setattr__(self, "margin", float(m))
        if not 0.001 <= float(self.voxel) <= 0.05:
            raise ValueError(f"ClearanceOptions.voxel must be in [0.001, 0.05] m, got {self.voxel!r}")
        if isinstance(self.max_tested, bool) or not isinstance(self.max_tested, int) or self.max_tested < 1:
            raise ValueError(f"ClearanceOptions.max_tested must be an int >= 1, got {self.max_tested!r}")


class Blob(NamedTuple):
    """The visible points of the object near a mask's ``centre``: ``centroid`` (3,) world m, ``count`` points."""

    centroid: np.ndarray
    count: int


@dataclass(frozen=True, eq=False)
class Perception:
    """What one frame gave: ``grasps`` (world frame, best first as the detector ranked them, or by score after a
    clearance test; empty when the mask
    kept fewer than ``min_pixels`` pixels or the detector found none), the same grasps as ``candidates``
    stamped with ``stamp`` (s, the frame's capture time), the ``mask`` (H, W bool) they were detected in, the
    ``blob`` near the centre (or None) and ``detected``: whether the detector ran."""

    grasps: GraspSet
    candidates: tuple[Candidate, ...]
    mask: np.ndarray
    blob: Blob | None
    stamp: float
    detected: bool


def _pixel_rays(frame: RGBDFrame, pixel_rays: np.ndarray | None) -> np.ndarray:
    if pixel_rays is None:
        return rays(frame.K, frame.depth.shape)
    if pixel_rays.shape != (*frame.depth.shape, 3):
        raise ValueError(f"pixel rays must have shape {(*frame.depth.shape, 3)} (the depth image's, x 3), "
                         f"got {pixel_rays.shape}")
    return pixel_rays


def world_points(frame: RGBDFrame, pixel_rays: np.ndarray | None = None) -> np.ndarray:
    """(H, W, 3) float64 world points (m) of every pixel of ``frame`` (the camera's position where there is no
    reading: depth 0). ``pixel_rays``: ``rays(frame.K, frame.depth.shape)`` when the caller caches it."""
    T = frame.T_world_cam
    pc = _pixel_rays(frame, pixel_rays) * frame.depth[..., None]
    return pc @ T[:3, :3].T + T[:3, 3]


def world_ray_planes(frame: RGBDFrame, pixel_rays: np.ndarray | None = None) -> np.ndarray:
    """(3, H, W) float64: the world-frame direction of each pixel's ray scaled to unit depth (rotated
    ``pixel_rays``), one contiguous plane per world axis, so that world coordinate k of a pixel with depth d is
    ``planes[k] * d + T_world_cam[k, 3]``. Fixed for a fixed camera: cache it."""
    R = frame.T_world_cam[:3, :3]
    return np.ascontiguousarray(np.moveaxis(_pixel_rays(frame, pixel_rays) @ R.T, -1, 0))


def _world_xyz(frame: RGBDFrame, planes: np.ndarray | None, pixel_rays: np.ndarray | None) -> list[np.ndarray]:
    """The world X, Y, Z planes (H, W each, m) of ``frame``'s pixels (:func:`world_ray_planes`)."""
    if planes is None:
        planes = world_ray_planes(frame, pixel_rays)
    elif planes.shape != (3, *frame.depth.shape):
        raise ValueError(f"planes must be the frame's world_ray_planes, shape {(3, *frame.depth.shape)}, got "
                         f"{planes.shape}")
    t = frame.T_world_cam[:3, 3]
    d = frame.depth.astype(np.float64)
    return [planes[k] * d + t[k] for k in range(3)]


def in_spheres(points: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """(N,) bool: which of ``points`` (N, 3, m) lie strictly inside any sphere (``centres`` (K, 3), ``radii`` (K,),
    m). Squared distances by one matrix product, |p|^2 - 2 p.c + |c|^2."""
    pts = np.asarray(points, float)
    if not len(pts) or not len(centres):
        return np.zeros(len(pts), bool)
    d2 = np.einsum("ij,ij->i", pts, pts)[:, None] - 2.0 * (pts @ centres.T) + np.einsum("ij,ij->i", centres,
                                                                                          centres)[None]
    return (d2 < np.asarray(radii, float) ** 2).any(axis=1)


def _frame(frame: RGBDFrame) -> RGBDFrame:
    if not isinstance(frame, RGBDFrame):
        raise TypeError(f"frame must be a dyngrasp.geometry.RGBDFrame, got {type(frame).__name__}")
    if not np.isfinite(frame.T_world_cam).all() or not np.isfinite(frame.K).all():
        raise ValueError("frame K and T_world_cam must be finite")
    if not math.isfinite(float(frame.stamp)):
        raise ValueError(f"frame stamp (s) must be finite, got {frame.stamp!r}")
    return frame


def workspace_mask(frame: RGBDFrame, layout: SceneLayout, robot_q: np.ndarray, gripper_width: float,
                   options: MaskOptions, centre: np.ndarray | None = None, *, region: np.ndarray | None = None,
                   pixel_rays: np.ndarray | None = None, planes: np.ndarray | None = None
                   ) -> tuple[np.ndarray, Blob | None]:
    """The workspace mask (H, W bool) of ``frame`` and the blob near ``centre`` (see the module docstring).

    ``robot_q``: the 7 joint positions (rad) and ``gripper_width`` the opening (m) the robot's spheres are placed
    at; ``centre``: (3,) world point (m; its height is ignored) to restrict the mask to, or None; ``region``: (H,
    W) bool, only pixels inside it (an instance segmentation, a region of interest), or None; ``pixel_rays``:
    ``rays(frame.K, frame.depth.shape)`` when the caller caches it; ``planes``: :func:`world_ray_planes` of
    ``frame`` when the caller caches them (a fixed camera's are fixed). Bad input raises ``ValueError``
    (``TypeError`` for an argument of the wrong kind)."""
    frame = _frame(frame)
    if not isinstance(layout, SceneLayout):
        raise TypeError(f"layout must be a SceneLayout, got {type(layout).__name__}")
    if not isinstance(options, MaskOptions):
        raise TypeError(f"options must be MaskOptions, got {type(options).__name__}")
    q, width, centre, region = _mask_inputs(frame, robot_q, gripper_width, centre, region)
    m, blob, _ = _mask_xyz(frame.depth, _world_xyz(frame, planes, pixel_rays), layout, q, width, options, centre,
                           region)
    return m, blob


def _mask_inputs(frame: RGBDFrame, robot_q: np.ndarray, gripper_width: float, centre: np.ndarray | None,
                 region: np.ndarray | None) -> tuple[np.ndarray, float, np.ndarray | None, np.ndarray | None]:
    """The checked (q, width, centre, region) of a mask of ``frame`` (see :func:`workspace_mask`)."""
    q = finite_vector(robot_q, 7, "robot_q (rad)")
    width = float(gripper_width)
    if not math.isfinite(width) or width < 0:
        raise ValueError(f"gripper_width must be a finite opening >= 0 (m), got {gripper_width!r}")
    if centre is not None:
        centre = finite_vector(centre, 3, "mask centre (world, m)")
    if region is not None:
        region = np.asarray(region)
        if region.shape != frame.depth.shape or region.dtype != bool:
            raise ValueError(f"region must be a bool mask of the depth image's shape {frame.depth.shape}, got "
                             f"{region.dtype} {region.shape}")
    return q, width, centre, region


def _mask_xyz(depth: np.ndarray, xyz: list[np.ndarray], layout: SceneLayout, q: np.ndarray, width: float,
              options: MaskOptions, centre: np.ndarray | None, region: np.ndarray | None,
              box: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, Blob | None, np.ndarray]:
    """:func:`workspace_mask` on checked input, from the world X, Y, Z planes ``xyz`` of the pixels, inside the
    world box ``box`` (lo, hi) too when given; also the (N, 3) world points of the kept pixels."""
    X, Y, Z = xyz
    lo, hi = layout.workspace
    if box is not None:
        lo, hi = np.maximum(lo, box[0]), np.minimum(hi, box[1])
    support = layout.support_height
    m = depth > 0
    for k, c in enumerate((X, Y, Z)):  # one axis at a time: far faster than (P >= lo).all(-1) on (H, W, 3)
        m &= c >= lo[k]
        m &= c <= hi[k]
    if region is not None:
        m &= region
    if support is not None and options.mode == "foreground":
        m &= Z > support + options.fg_height
    if centre is not None:
        m &= (X - centre[0]) ** 2 + (Y - centre[1]) ** 2 < options.track_radius ** 2
    vv, uu = np.nonzero(m)
    blob = None
    pts = np.zeros((0, 3))
    if len(vv):
        c, r = robot_spheres(q, width, link_radius=options.link_radius, hand_radius=options.hand_radius,
                             finger_radius=options.finger_radius)
        pts = np.stack([X[vv, uu], Y[vv, uu], Z[vv, uu]], axis=1)
        inside = in_spheres(pts, c, r)
        m[vv[inside], uu[inside]] = False
        pts = pts[~inside]
        above = pts if support is None else pts[pts[:, 2] > support + options.fg_height]
        if centre is not None and len(above):  # the tracked object's visible points: centroid and count
            blob = Blob(above.mean(axis=0), len(above))
    return m, blob, pts


#: The skin-colour box in YCrCb (OpenCV's 8-bit Cr and Cb), the classic rule of Chai and Ngan (1999):
#: Cr in [133, 173], Cb in [77, 127]. Brightness (Y) is left free, so shading does not matter.
SKIN_CR, SKIN_CB = (133, 173), (77, 127)


def skin_pixels(rgb: np.ndarray, grow: int = 2) -> np.ndarray:
    """(H, W) bool: the pixels of ``rgb`` (H, W, 3 uint8) whose colour is skin-like (:data:`SKIN_CR`,
    :data:`SKIN_CB`), grown by ``grow`` px (a dilation) so that the blended edge pixels go too."""
    import cv2

    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"rgb must be an (H, W, 3) uint8 image, got {rgb.dtype} {rgb.shape}")
    ycc = cv2.cvtColor(rgb, cv2.COLOR_RGB2YCrCb)
    m = cv2.inRange(ycc, (0, SKIN_CR[0], SKIN_CB[0]), (255, SKIN_CR[1], SKIN_CB[1]))
    if grow > 0:
        m = cv2.dilate(m, np.ones((2 * grow + 1, 2 * grow + 1), np.uint8))
    return m > 0


class Perceiver:
    """Workspace mask + any grasp detector -> world-frame grasp candidates with their capture time.

    ``detector``: anything with ``detect(frame, mask) -> GraspSet`` (camera frame); ``layout``: the scene's
    :class:`SceneLayout`; ``options``: :class:`MaskOptions`; ``clearance``: the observed-clearance test
    (:class:`ClearanceOptions`, None: none); ``denoise``: when to filter the depth (None: never);
    ``exclude_skin``: leave skin-coloured pixels (:func:`skin_pixels`: a giver's hand) out of the mask the
    detector sees (they stay obstacles to the clearance test). It keeps the pixel rays and world ray planes of the
    last camera, and counters, nothing else between frames."""

    def __init__(self, detector: GraspDetector, layout: SceneLayout, options: MaskOptions | None = None,
                 clearance: ClearanceOptions | None = None, denoise: DenoiseOptions | None = None,
                 exclude_skin: bool = False) -> None:
        if not callable(getattr(detector, "detect", None)):
            raise TypeError(f"detector must have a detect(frame, mask) method, got {type(detector).__name__}")
        if not isinstance(layout, SceneLayout):
            raise TypeError(f"layout must be a SceneLayout, got {type(layout).__name__}")
        options = MaskOptions() if options is None else options
        if not isinstance(options, MaskOptions):
            raise TypeError(f"options must be MaskOptions, got {type(options).__name__}")
        if clearance is not None and not isinstance(clearance, ClearanceOptions):
            raise TypeError(f"clearance must be ClearanceOptions or None, got {type(clearance).__name__}")
        if denoise is not None and not isinstance(denoise, DenoiseOptions):
            raise TypeError(f"denoise must be DenoiseOptions or None, got {type(denoise).__name__}")
        self.detector = detector
        self.layout = layout
        self.options = options
        self.clearance = clearance
        self.denoise = denoise
        self.exclude_skin = bool(exclude_skin)
        self.rejected = 0  # grasps the clearance test dropped, over the Perceiver's life
        self.denoised = 0  # frames filtered (depth_filter.denoise_depth) because their depth noise was high
        self.depth_noise = 0.0  # m, the last frame's estimated depth noise (0.0 when denoise is None or never)
        self._rays: tuple[tuple, np.ndarray] | None = None  # ((shape, K bytes), rays)
        self._planes: tuple[tuple, np.ndarray] | None = None  # ((shape, K bytes, R bytes), world ray planes)

    def pixel_rays(self, frame: RGBDFrame) -> np.ndarray:
        """``rays(frame.K, frame.depth.shape)``, cached for the last intrinsics and image size."""
        key = (frame.depth.shape, frame.K.tobytes())
        if self._rays is None or self._rays[0] != key:
            self._rays = (key, rays(frame.K, frame.depth.shape))
        return self._rays[1]

    def world_planes(self, frame: RGBDFrame) -> np.ndarray:
        """:func:`world_ray_planes` of ``frame``, cached for the last intrinsics, image size and camera rotation."""
        key = (frame.depth.shape, frame.K.tobytes(), frame.T_world_cam[:3, :3].tobytes())
        if self._planes is None or self._planes[0] != key:
            self._planes = (key, world_ray_planes(frame, self.pixel_rays(frame)))
        return self._planes[1]

    def mask(self, frame: RGBDFrame, robot_state: RobotState, centre: np.ndarray | None = None,
             region: np.ndarray | None = None) -> tuple[np.ndarray, Blob | None]:
        """:func:`workspace_mask` of ``frame`` with the robot at ``robot_state`` (its ``q`` and ``width``)."""
        if not isinstance(robot_state, RobotState):
            raise TypeError(f"robot_state must be a dyngrasp.panda.RobotState, got {type(robot_state).__name__}")
        frame = _frame(frame)
        return workspace_mask(frame, self.layout, robot_state.q, robot_state.width, self.options, centre,
                              region=region, planes=self.world_planes(frame))

    def _clear(self, grasps: GraspSet, frame: RGBDFrame, robot_state: RobotState,
               xyz: list[np.ndarray]) -> GraspSet:
        """The best ``max_tested`` grasps whose hand and approach corridor hold no observed point."""
        from .panda import MAX_OPENING
        from .panda_hand import PANDA_HAND, PANDA_HAND_HALF_WIDTH, panda_box_test
        from .pointcloud import voxel_filter

        c = self.clearance
        g = grasps.sorted()[: c.max_tested]
        opts = MaskOptions(mode="foreground", fg_height=self.options.fg_height, link_radius=self.options.link_radius,
                           hand_radius=self.options.hand_radius, finger_radius=self.options.finger_radius)
        # only points the hand can reach: its boxes' farthest corner from the grasp point, plus the corridor and
        # the margin, around the grasps' centres (an axis-aligned bound: it keeps every point the test could hit)
        corner = math.sqrt((PANDA_HAND[-1][1] + float(g.depths.max())) ** 2 + PANDA_HAND_HALF_WIDTH ** 2
                           + (PANDA_HAND[-1][2] / 2) ** 2)
        reach = max(c.corridor) + c.margin + corner
        box = (g.translations.min(axis=0) - reach, g.translations.max(axis=0) + reach)
        _, _, pts = _mask_xyz(frame.depth, xyz, self.layout, robot_state.q, robot_state.width, opts, None, None, box)
        if not len(pts):
            return g
        pts = voxel_filter(pts, c.voxel)
        x, y = g.rotations[:, :, 0], g.rotations[:, :, 1]  # approach, closing axis
        sides = (0.0, c.margin, -c.margin) if c.margin > 0 else (0.0,)
        shifts = [(back, side) for back in c.corridor for side in sides]  # all tested in one batch
        t = np.concatenate([g.translations - back * x + side * y for back, side in shifts])
        n = len(shifts)
        hit = panda_box_test(pts, t, np.tile(g.rotations, (n, 1, 1)), np.full(n * len(g), MAX_OPENING),
                             np.tile(g.depths, n)).reshape(n, len(g)).any(axis=0)
        self.rejected += int(hit.sum())
        return g[np.nonzero(~hit)[0]]

    def perceive(self, frame: RGBDFrame, robot_state: RobotState, centre: np.ndarray | None = None,
                 min_pixels: int = 30, region: np.ndarray | None = None) -> Perception:
        """Mask ``frame`` (its depth filtered first where ``denoise`` says so: :mod:`dyngrasp.depth_filter`)
        within ``track_radius`` of ``centre`` (world m) and inside ``region`` ((H, W) bool) when given, detect in
        the mask when it keeps at least ``min_pixels`` pixels, and return the grasps in the world frame stamped
        with ``frame.stamp`` (s). Bad input (see :func:`workspace_mask`) and a detector that returns something
        other than a camera-frame ``GraspSet`` raise."""
        if isinstance(min_pixels, bool) or not isinstance(min_pixels, (int, np.integer)) or min_pixels < 0:
            raise ValueError(f"min_pixels must be an integer >= 0, got {min_pixels!r}")
        frame = _frame(frame)
        if self.denoise is not None:
            depth, self.depth_noise, filtered = filter_frame_depth(frame.depth, self.denoise)
            if filtered:
                self.denoised += 1
                frame = dataclasses.replace(frame, depth=depth)
        if not isinstance(robot_state, RobotState):
            raise TypeError(f"robot_state must be a dyngrasp.panda.RobotState, got {type(robot_state).__name__}")
        q, width, centre, region = _mask_inputs(frame, robot_state.q, robot_state.width, centre, region)
        xyz = _world_xyz(frame, self.world_planes(frame), None)  # one set of world planes for both masks
        m, blob, _ = _mask_xyz(frame.depth, xyz, self.layout, q, width, self.options, centre, region)
        if self.exclude_skin:  # a giver's hand: not a grasp target (it stays an obstacle for the clearance test)
            m &= ~skin_pixels(frame.rgb)
        stamp = float(frame.stamp)
        detected = bool(m.sum() >= min_pixels)
        grasps = GraspSet.empty("world")
        if detected:
            g = self.detector.detect(frame, m)
            if not isinstance(g, GraspSet):
                raise TypeError(f"detector.detect must return a GraspSet, got {type(g).__name__}")
            if g.frame != "camera":
                raise ValueError(f"detector.detect must return camera-frame grasps, got frame {g.frame!r}")
            if len(g):
                grasps = g.transformed(frame.T_world_cam, "world")
            if len(grasps) and self.clearance is not None:
                grasps = self._clear(grasps, frame, robot_state, xyz)
        return Perception(grasps, tuple(candidates_from_grasps(grasps, stamp)), m, blob, stamp, detected)
