"""The registered scenes. Each is a thin :class:`~envs.core.GraspEnv` with its own rules."""

from __future__ import annotations

from .core import GraspEnv

__all__ = ["ConveyorGraspEnv", "HandoverGraspEnv", "ClutterGraspEnv"]

_COMMON = """
    **Observation** (``Dict``): ``rgb`` uint8 (H, W, 3) and ``depth`` float32 (H, W), or
    (H, W, 1) with ``camera.depth_layout="hw1"``, in metres (0 = no reading) from the
    RGB-D sensor (default 640x360, one frame per control step, fixed eye-to-hand;
    ``camera.mount="wrist"`` puts it on the hand), and ``robot`` float32 (22,): 7 joint
    positions (rad), 7 joint velocities (rad/s), end-effector position (m) and quaternion
    (x, y, z, w) in the world frame, gripper opening (m); clipped to +-10.
    ``obs_mode="state"`` keeps only ``robot``. The camera's ``K`` (3x3) and
    ``T_world_cam`` (4x4) are ``env.unwrapped.camera.K`` / ``.T_world_cam`` and in the
    reset ``info`` (``camera_K``, ``camera_T_world_cam``); ``env.unwrapped.frame(obs)``
    gives a :class:`dyngrasp.geometry.RGBDFrame` (K, pose and capture stamp of the
    observation's frame). Privileged ground truth (object names, poses, velocities,
    extents) is only in ``info["objects"]``, and the obstacles' boxes (the giver's hand,
    the belt's side rails; ``{{"name", "lo", "hi"}}``, world, m) only in ``info["obstacles"]``.

    **Public scene description** (``env.unwrapped.scene_description(margin=0.0,
    max_height=0.3)``, a :class:`dyngrasp.perception.SceneDescription`): the scene's name,
    its layout (support height, workspace box; the ``margin`` and ``max_height`` m it is
    grown by where the scene allows), ``control_dt``, the action's speed limits, the
    control and observation modes and the camera's K. With the observation and
    ``frame(obs)`` it is all a non-privileged policy uses (no other env attribute).

    **Action** (``Box(-1, 1, (7,))`` for ``robot.control_mode="ee_twist"``, the default):
    a world-frame end-effector twist (vx, vy, vz, wx, wy, wz) scaled by
    ``robot.max_linear_speed`` (0.6 m/s) and ``robot.max_angular_speed`` (2 rad/s), then a
    gripper command (> 0 close, <= 0 open). ``joint_velocity`` mode: ``Box(-1, 1, (8,))``,
    7 joint velocities as fractions of their limits, then the gripper. Values outside
    [-1, 1] are clipped; NaN or inf raises ``ValueError``. One ``step`` advances
    ``env.unwrapped.control_dt`` seconds (1/20 s over 12 physics steps at 240 Hz).

    **Reward**: ``task.reward_mode="sparse"`` (default): 1 on the step the success rule
    is met, else 0. ``"dense"``: each step ``-0.5 * min(d, 1)`` where ``d`` is the
    end-effector distance (m) to the nearest object, plus ``0.25 + 0.25 * min(1,
    lift / lift_height)`` while an object is held between both fingers, ``+10`` on
    success and ``-5`` on a failure that ends the episode.

    **Success and failure** (``info`` and ``env.unwrapped.task.evaluate()``): success when
    an object is at least ``task.lift_height`` (0.10 m) above where it was picked and held
    between both fingers for ``task.hold_time`` (1.0 s). Failure flags: ``dropped`` (lifted
    2 cm, then no longer between both fingers for 0.25 s), ``knocked_off`` (an object fell
    from its support without being held), ``missed`` (objects left the reachable
    region), ``collision`` (a robot link pushed the table, belt, platform or hand with more
    than 1 N), ``timeout`` (``task.time_limit``, reported as truncation). ``info["failure"]``
    names the first. Success and failures other than timeout terminate the episode.

    **Arguments**: every key of ``configs/{scene}.yaml``, as nested dicts
    (``conveyor={{"speed": 0.1}}``) or dotted names (``**{{"conveyor.speed": 0.1}}``):
    ``obs_mode``, ``objects`` (``seen``/``similar``/``novel``/``all`` or a folder of URDF/OBJ
    files), ``sim``, ``robot``, ``camera`` (``renderer``: ``auto``/``raycast``/``tiny``,
    ``sensor``, ``depth_layout``, ``depth_noise``, ``dropout``, ``latency_steps``,
    ``frame_every``, ...), ``task`` and the
    scene section; plus ``render_mode`` (``"human"`` opens the PyBullet GUI,
    ``"rgb_array"`` returns a third-person 480x360 view). Unknown keys raise
    ``ConfigError`` listing the valid ones.

    **Depth sensor** (``camera.sensor``): ``ideal`` (default) gives the renderer's exact
    depth; ``stereo`` passes it through the active-stereo model
    :func:`dyngrasp.sensor_model.stereo_depth` (occlusion shadows, invalid depth edges,
    noise growing with range squared, dropout on dark surfaces). Order: render, sensor
    model, ``depth_noise``, ``dropout``; all draws come from the RNG seeded by
    ``reset(seed=...)``, so a seed reproduces an episode exactly.

    **Depth layout and Stable-Baselines3** (``camera.depth_layout``): ``hw`` (default) gives
    ``depth`` as (H, W); ``hw1`` as (H, W, 1) float32, the 3-D image shape SB3's CNN
    extractors accept (``env.unwrapped.frame(obs)`` gives (H, W) depth in both). SB3 only
    treats uint8 spaces bounded [0, 255] as images by default, so float depth needs, with
    ``MultiInputPolicy``: ``policy_kwargs=dict(normalize_images=False)`` (else the depth goes
    to an MLP, not a CNN). That switch turns off SB3's /255 scaling and its automatic
    channels-last to channels-first transpose (``VecTransposeImage``) for every image
    key, ``rgb`` included, while ``NatureCNN`` reads channels from the first axis. So the
    user must also give the policy channels-first, scaled images, e.g. an observation
    wrapper that turns ``rgb`` into float32 (3, H, W) in [0, 1] and ``depth`` into
    (1, H, W) (optionally divided by ``camera.far``). Alternatively keep SB3's default
    preprocessing by quantising depth to uint8: a wrapper mapping ``depth`` to
    ``Box(0, 255, (H, W, 1), uint8)``, for example ``round(255 * depth / camera.far)``.
    SB3's ``check_env`` warns that the float depth Box "seems to be an image" but is not
    uint8; that warning is expected with float depth.
"""


class ConveyorGraspEnv(GraspEnv):
    __doc__ = """Grasp one of a stream of objects carried past the robot.

    **Description**: a belt 0.3 m wide runs along world +y at x = 0.5 m in front of a
    Franka Panda. Objects (default 3, 0.3 m apart) enter at y = -0.45 m with random
    lateral offset (+-8 cm) and yaw and ride the belt by friction (the belt is a slab on
    a driven prismatic joint). ``conveyor.speed`` in (0, 1.0] m/s (default 0.05).
    ``conveyor.motion``: ``constant``, ``stop_and_go`` (3 s moving, 1.5 s stopped, cosine
    ramps), ``varying`` (smooth random speed between 0.4x and 1.6x), ``curved`` (each
    object on its own driven platform along an arc of radius 0.55 m around the base).
    The robot may grasp any of the objects; ``missed`` is raised when all have passed
    y = 0.45 m.
""" + _COMMON.format(scene="conveyor") + """
    **Version history**: v0: first release.
    """
    scene = "conveyor"


class HandoverGraspEnv(GraspEnv):
    __doc__ = """Take an object from a simulated giver hand.

    **Description**: a hand (palm plate and forearm on the far side) holds an object and brings
    it from outside the workspace (x in [0.9, 1.1] m) along a minimum-jerk reach of
    1.5-2.5 s to a random handover pose (x in [0.4, 0.6], y in [-0.2, 0.2], z in
    [0.2, 0.4] m). ``handover.motion``: ``reach_hold`` (then hold with 3 mm, 6 Hz tremor and
    a 1 cm/s drift) or ``reach_move`` (then keep moving on a slow loop at 5 cm/s). The
    robot may act from the first step. The hand lets go once both fingers have held the
    object for 0.1 s, then withdraws. Touching the hand is a ``collision``.
""" + _COMMON.format(scene="handover") + """
    **Version history**: v0: first release.
    """
    scene = "handover"


class ClutterGraspEnv(GraspEnv):
    __doc__ = """Clear a cluttered workspace.

    **Description**: 6-12 objects at random positions and orientations in a 50 x 50 cm
    workspace centred at (0.5, 0) m, each placed 3 mm above the table or the objects under
    it (``clutter.spawn="stack"``; ``"drop"`` releases them from 6-50 cm), settle (until all
    move slower than 1 cm/s, at most 1 s) before time 0. Every close of
    the gripper starts an attempt; an object that meets the success rule is removed
    (a successful attempt); opening the gripper ends a failed one. Success: the
    workspace is clear. ``missed``: objects remain after ``clutter.max_attempts`` (15);
    objects pushed off the table count in ``knocked_off_count`` and set ``knocked_off``.
    ``info`` also holds ``attempts``, ``successful_attempts``, ``objects`` and ``remaining``.
""" + _COMMON.format(scene="clutter") + """
    **Version history**: v0: first release.
    """
    scene = "clutter"
