"""The PyBullet facade: the only module that talks to pybullet.

One :class:`Sim` owns one ``BulletClient`` (its own physics server), so envs are
independent and can run in threads or subprocesses. Bodies are addressed by name.
``reset()`` wipes the world with ``resetSimulation`` so that every episode starts
from the same solver state (resets are deterministic, also after an earlier episode).
Units: metres, radians, seconds, kilograms; quaternions (x, y, z, w).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import pybullet as pb
import pybullet_data
import trimesh
from pybullet_utils import bullet_client

from dyngrasp.objects import CatalogueObject
from dyngrasp.shape_families import MAX_PARTS

__all__ = ["Sim", "ShapePart", "Contact"]


@dataclass
class ShapePart:
    """Visual geometry of one link for the ray-cast renderer: a mesh in the link's URDF
    frame (the frame :meth:`Sim.link_frame_poses` reports), a colour and a cache key."""

    body: str
    link: int
    mesh: trimesh.Trimesh
    rgba: tuple[float, float, float, float]
    key: tuple = ()


@dataclass
class Contact:
    """One contact point: links on body A and B, normal force (N), position on A (world)."""

    link_a: int
    link_b: int
    force: float
    position: np.ndarray


class Sim:
    """Owns one PyBullet physics server; bodies by name; a small verb set."""

    def __init__(self, gui: bool = False, physics_hz: float = 240.0, solver_iterations: int = 10,
                 gravity: float = -9.81) -> None:
        self.gui = gui
        self.physics_hz = float(physics_hz)
        self.solver_iterations = int(solver_iterations)
        self.gravity = float(gravity)
        self._client: bullet_client.BulletClient | None = bullet_client.BulletClient(
            connection_mode=pb.GUI if gui else pb.DIRECT
        )
        self._bodies: dict[str, int] = {}
        self._constraints: dict[str, int] = {}
        self.time = 0.0
        self._reset_world()

    # ---------------------------------------------------------------- lifecycle
    @property
    def client(self) -> bullet_client.BulletClient:
        if self._client is None:
            raise RuntimeError("this simulation was closed")
        return self._client

    def _reset_world(self) -> None:
        c = self.client
        c.resetSimulation()
        c.setAdditionalSearchPath(pybullet_data.getDataPath())
        c.setPhysicsEngineParameter(
            fixedTimeStep=1.0 / self.physics_hz,
            numSolverIterations=self.solver_iterations,
            deterministicOverlappingPairs=1,
            numSubSteps=0,
        )
        c.setGravity(0.0, 0.0, self.gravity)
        self._bodies.clear()
        self._constraints.clear()
        self._com_inv: dict[int, np.ndarray | None] = {}
        self.time = 0.0

    def reset(self) -> None:
        """Remove everything and start a fresh world at time 0."""
        self._reset_world()

    def close(self) -> None:
        if self._client is not None:
            with contextlib.suppress(Exception):
                self._client.disconnect()
            self._client = None

    @contextlib.contextmanager
    def no_rendering(self) -> Iterator[None]:
        """Switch the GUI's drawing off while a scene is built (no-op headless)."""
        if self.gui:
            self.client.configureDebugVisualizer(pb.COV_ENABLE_RENDERING, 0)
        try:
            yield
        finally:
            if self.gui:
                self.client.configureDebugVisualizer(pb.COV_ENABLE_RENDERING, 1)

    @contextlib.contextmanager
    def time_step(self, hz: float) -> Iterator[None]:
        """Step at ``hz`` instead of ``physics_hz`` inside the block (``time`` does not advance
        correctly there: callers reset it)."""
        self.client.setPhysicsEngineParameter(fixedTimeStep=1.0 / hz)
        try:
            yield
        finally:
            self.client.setPhysicsEngineParameter(fixedTimeStep=1.0 / self.physics_hz)

    def step(self) -> None:
        """Advance one physics step (1 / physics_hz seconds)."""
        self.client.stepSimulation()
        self.time += 1.0 / self.physics_hz

    # ---------------------------------------------------------------- bodies
    def body_id(self, name: str) -> int:
        try:
            return self._bodies[name]
        except KeyError:
            raise KeyError(f"no body named {name!r}; bodies: {', '.join(self._bodies)}") from None

    def has_body(self, name: str) -> bool:
        return name in self._bodies

    @property
    def body_names(self) -> list[str]:
        return list(self._bodies)

    def _register(self, name: str, uid: int) -> int:
        if name in self._bodies:
            raise ValueError(f"a body named {name!r} already exists")
        self._bodies[name] = uid
        return uid

    def load_urdf(self, name: str, path: str, position=(0, 0, 0), quat=(0, 0, 0, 1), fixed: bool = False,
                  scale: float = 1.0, self_collision: bool = False) -> int:
        flags = pb.URDF_ENABLE_CACHED_GRAPHICS_SHAPES
        if self_collision:
            flags |= pb.URDF_USE_SELF_COLLISION | pb.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT
        uid = self.client.loadURDF(path, list(position), list(quat), useFixedBase=fixed,
                                   globalScaling=scale, flags=flags)
        return self._register(name, uid)

    def create_box(self, name: str, half_extents, position, quat=(0, 0, 0, 1), mass: float = 0.0,
                   rgba=(0.7, 0.7, 0.7, 1.0), friction: float = 0.8, collide: bool = True) -> int:
        c = self.client
        col = c.createCollisionShape(pb.GEOM_BOX, halfExtents=list(half_extents)) if collide else -1
        vis = c.createVisualShape(pb.GEOM_BOX, halfExtents=list(half_extents), rgbaColor=list(rgba))
        uid = c.createMultiBody(mass, col, vis, list(position), list(quat))
        if collide:
            c.changeDynamics(uid, -1, lateralFriction=friction)
        return self._register(name, uid)

    def create_prismatic_slab(self, name: str, half_extents, position, axis, rgba, friction: float,
                              mass: float = 20.0) -> int:
        """A box riding a prismatic joint along ``axis`` (world) from a fixed, collision-free anchor:
        a conveyor belt surface that carries objects by friction."""
        c = self.client
        col = c.createCollisionShape(pb.GEOM_BOX, halfExtents=list(half_extents))
        vis = c.createVisualShape(pb.GEOM_BOX, halfExtents=list(half_extents), rgbaColor=list(rgba))
        uid = c.createMultiBody(
            baseMass=0.0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=-1, basePosition=list(position),
            linkMasses=[mass], linkCollisionShapeIndices=[col], linkVisualShapeIndices=[vis],
            linkPositions=[[0, 0, 0]], linkOrientations=[[0, 0, 0, 1]],
            linkInertialFramePositions=[[0, 0, 0]], linkInertialFrameOrientations=[[0, 0, 0, 1]],
            linkParentIndices=[0], linkJointTypes=[pb.JOINT_PRISMATIC], linkJointAxis=[list(axis)],
        )
        c.changeDynamics(uid, 0, lateralFriction=friction, linearDamping=0.0, angularDamping=0.0,
                         jointDamping=0.0)
        c.setJointMotorControl2(uid, 0, pb.VELOCITY_CONTROL, targetVelocity=0.0, force=5000.0)
        return self._register(name, uid)

    def create_object(self, name: str, obj: CatalogueObject, position, quat=(0, 0, 0, 1)) -> int:
        """Spawn a catalogue object with its mass and friction; body frame = the object's frame. A ``compound``
        is one rigid body with one convex collision (and visual) shape per part."""
        c = self.client
        if obj.kind == "urdf":
            uid = c.loadURDF(obj.path, list(position), list(quat))
            for link in range(-1, c.getNumJoints(uid)):
                c.changeDynamics(uid, link, lateralFriction=obj.friction)
            return self._register(name, uid)
        off = [-o for o in obj.offset]
        if obj.kind == "compound":
            col, vis = self._compound_shapes(obj)
        elif obj.kind == "mesh":
            scale = [obj.scale] * 3
            col = c.createCollisionShape(pb.GEOM_MESH, fileName=obj.path, meshScale=scale, collisionFramePosition=off)
            vis = c.createVisualShape(pb.GEOM_MESH, fileName=obj.path, meshScale=scale, rgbaColor=list(obj.rgba),
                                      visualFramePosition=off)
        else:
            kw = _primitive_kwargs(obj.kind, obj.dims)
            col = c.createCollisionShape(kw.pop("shape"), **kw)
            kw = _primitive_kwargs(obj.kind, obj.dims, visual=True)
            vis = c.createVisualShape(kw.pop("shape"), rgbaColor=list(obj.rgba), **kw)
        if col < 0:
            raise ValueError(f"pybullet could not build a collision shape for object {obj.name!r} ({obj.path})")
        uid = c.createMultiBody(obj.mass, col, vis, list(position), list(quat))
        if obj.kind == "compound":  # createVisualShapeArray takes no colour: set it on all the parts at once
            c.changeVisualShape(uid, -1, rgbaColor=list(obj.rgba))
        # resting objects may sleep (they wake when anything awake touches them): halves clutter's cost
        c.changeDynamics(uid, -1, lateralFriction=obj.friction, spinningFriction=0.002, rollingFriction=0.0002,
                         restitution=0.05, activationState=pb.ACTIVATION_STATE_ENABLE_SLEEPING)
        return self._register(name, uid)

    def _compound_shapes(self, obj: CatalogueObject) -> tuple[int, int]:
        """Collision and visual shape arrays of a ``compound`` object: one convex shape per part, posed in
        the body frame (m, quaternion x, y, z, w). The centre of mass stays at the body origin."""
        if not 0 < len(obj.parts) <= MAX_PARTS:  # pybullet silently drops shapes past the 16th of an array
            raise ValueError(f"compound object {obj.name!r} has {len(obj.parts)} parts; 1 to {MAX_PARTS} fit a body")
        types, radii, halves, lengths = [], [], [], []
        for kind, dims, _, _ in obj.parts:
            if kind == "box":
                types.append(pb.GEOM_BOX)
                radii.append(0.0)
                halves.append([d / 2 for d in dims])
                lengths.append(0.0)
            elif kind == "cylinder":
                types.append(pb.GEOM_CYLINDER)
                radii.append(float(dims[0]))
                halves.append([0.0, 0.0, 0.0])
                lengths.append(float(dims[1]))
            else:
                raise ValueError(f"compound object {obj.name!r}: unknown part kind {kind!r} (box or cylinder)")
        pos = [list(p[2]) for p in obj.parts]
        orn = [list(p[3]) for p in obj.parts]
        c = self.client
        col = c.createCollisionShapeArray(shapeTypes=types, radii=radii, halfExtents=halves, lengths=lengths,
                                          collisionFramePositions=pos, collisionFrameOrientations=orn)
        vis = c.createVisualShapeArray(shapeTypes=types, radii=radii, halfExtents=halves, lengths=lengths,
                                       visualFramePositions=pos, visualFrameOrientations=orn)
        return col, vis

    def remove_body(self, name: str) -> None:
        uid = self._bodies.pop(name)
        self._com_inv.pop(uid, None)  # PyBullet may give the id to the next body
        self.client.removeBody(uid)

    def set_color(self, name: str, link: int, rgba) -> None:
        self.client.changeVisualShape(self.body_id(name), link, rgbaColor=list(rgba))

    def change_dynamics(self, name: str, link: int = -1, **kwargs) -> None:
        self.client.changeDynamics(self.body_id(name), link, **kwargs)

    def disable_collision(self, a: str, b: str, link_a: int = -1, link_b: int = -1) -> None:
        self.client.setCollisionFilterPair(self.body_id(a), self.body_id(b), link_a, link_b, 0)

    # ---------------------------------------------------------------- state
    def get_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        p, q = self.client.getBasePositionAndOrientation(self.body_id(name))
        return np.array(p), np.array(q)

    def set_pose(self, name: str, position, quat) -> None:
        """Teleport a body (for building a scene at reset, not during an episode)."""
        self.client.resetBasePositionAndOrientation(self.body_id(name), list(position), list(quat))

    def get_velocity(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        v, w = self.client.getBaseVelocity(self.body_id(name))
        return np.array(v), np.array(w)

    def set_velocity(self, name: str, linear, angular=(0, 0, 0)) -> None:
        self.client.resetBaseVelocity(self.body_id(name), list(linear), list(angular))

    def aabb(self, name: str, link: int = -1) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = self.client.getAABB(self.body_id(name), link)
        return np.array(lo), np.array(hi)

    def num_joints(self, name: str) -> int:
        return self.client.getNumJoints(self.body_id(name))

    def joint_info(self, name: str, joint: int) -> dict:
        ji = self.client.getJointInfo(self.body_id(name), joint)
        return {"name": ji[1].decode(), "type": ji[2], "lower": ji[8], "upper": ji[9], "max_force": ji[10],
                "max_velocity": ji[11], "link_name": ji[12].decode()}

    def joint_states(self, name: str, joints) -> tuple[np.ndarray, np.ndarray]:
        st = self.client.getJointStates(self.body_id(name), list(joints))
        return np.array([s[0] for s in st]), np.array([s[1] for s in st])

    def reset_joints(self, name: str, joints, positions, velocities=None) -> None:
        uid = self.body_id(name)
        velocities = np.zeros(len(joints)) if velocities is None else velocities
        for j, q, v in zip(joints, positions, velocities):
            self.client.resetJointState(uid, j, float(q), float(v))

    def velocity_control(self, name: str, joints, velocities, forces) -> None:
        self.client.setJointMotorControlArray(self.body_id(name), list(joints), pb.VELOCITY_CONTROL,
                                              targetVelocities=list(map(float, velocities)),
                                              forces=list(map(float, forces)))

    def position_control(self, name: str, joints, positions, forces, max_velocity: float | None = None) -> None:
        uid = self.body_id(name)
        for j, q, f in zip(joints, positions, forces):
            kw = {"maxVelocity": float(max_velocity)} if max_velocity is not None else {}
            self.client.setJointMotorControl2(uid, j, pb.POSITION_CONTROL, targetPosition=float(q), force=float(f),
                                              **kw)

    def link_pose(self, name: str, link: int) -> tuple[np.ndarray, np.ndarray]:
        """World pose of a link's URDF frame."""
        if link < 0:
            return self.get_pose(name)
        s = self.client.getLinkState(self.body_id(name), link, computeForwardKinematics=True)
        return np.array(s[4]), np.array(s[5])

    def jacobian(self, name: str, link: int, q_movable, local_point=(0, 0, 0)) -> tuple[np.ndarray, np.ndarray]:
        """Linear and angular Jacobians (3 x n_movable) of a point on a link, world frame."""
        z = [0.0] * len(q_movable)
        jl, ja = self.client.calculateJacobian(self.body_id(name), link, list(local_point),
                                               list(map(float, q_movable)), z, z)
        return np.array(jl), np.array(ja)

    # ---------------------------------------------------------------- constraints
    def create_fixed_constraint(self, key: str, child: str, position, quat=(0, 0, 0, 1),
                                parent: str | None = None, parent_position=(0, 0, 0), parent_quat=(0, 0, 0, 1),
                                child_position=(0, 0, 0), child_quat=(0, 0, 0, 1), max_force: float = 500.0) -> int:
        """Fix ``child`` to the world at ``position``/``quat`` (``parent=None``) or to ``parent``'s base."""
        c = self.client
        if parent is None:
            cid = c.createConstraint(self.body_id(child), -1, -1, -1, pb.JOINT_FIXED, [0, 0, 0],
                                     list(child_position), list(position), list(child_quat), list(quat))
        else:
            cid = c.createConstraint(self.body_id(parent), -1, self.body_id(child), -1, pb.JOINT_FIXED, [0, 0, 0],
                                     list(parent_position), list(child_position), list(parent_quat), list(child_quat))
        c.changeConstraint(cid, maxForce=max_force)
        self._constraints[key] = cid
        return cid

    def create_gear_constraint(self, key: str, body: str, link_a: int, link_b: int, ratio: float = -1.0,
                               max_force: float = 100.0) -> int:
        """Couple two joints of ``body`` (q_a = -ratio * q_b): the Panda's mechanically coupled fingers."""
        uid = self.body_id(body)
        cid = self.client.createConstraint(uid, link_a, uid, link_b, pb.JOINT_GEAR, [1, 0, 0], [0, 0, 0], [0, 0, 0])
        self.client.changeConstraint(cid, gearRatio=ratio, erp=0.2, maxForce=max_force)
        self._constraints[key] = cid
        return cid

    def move_constraint(self, key: str, position, quat, max_force: float) -> None:
        """Drive a world-fixed constraint's target pose (a moving platform or hand)."""
        self.client.changeConstraint(self._constraints[key], jointChildPivot=list(position),
                                     jointChildFrameOrientation=list(quat), maxForce=max_force)

    def remove_constraint(self, key: str) -> None:
        cid = self._constraints.pop(key, None)
        if cid is not None:
            self.client.removeConstraint(cid)

    def has_constraint(self, key: str) -> bool:
        return key in self._constraints

    # ---------------------------------------------------------------- contacts
    def contacts(self, a: str, b: str | None = None, link_a: int | None = None) -> list[Contact]:
        """Contact points of body ``a`` (optionally one link) with ``b`` (or with anything)."""
        kw = {"bodyA": self.body_id(a)}
        if b is not None:
            kw["bodyB"] = self.body_id(b)
        if link_a is not None:
            kw["linkIndexA"] = link_a
        return [Contact(cp[3], cp[4], cp[9], np.array(cp[5])) for cp in self.client.getContactPoints(**kw)]

    def contact_bodies(self, a: str, min_force: float = 0.0) -> dict[str, float]:
        """Names of bodies touching ``a`` with their total normal force (N)."""
        names = {uid: n for n, uid in self._bodies.items()}
        out: dict[str, float] = {}
        for cp in self.client.getContactPoints(bodyA=self.body_id(a)):
            n = names.get(cp[2])
            if n is not None and n != a:
                out[n] = out.get(n, 0.0) + cp[9]
        return {n: f for n, f in out.items() if f > min_force}

    def penetration(self, a: str) -> dict[str, float]:
        """Deepest interpenetration (m, > 0) of body ``a`` (any link) with each other body it overlaps,
        from the collision shapes at their current poses (no simulation step needed)."""
        names = {uid: n for n, uid in self._bodies.items()}
        ua = self.body_id(a)
        out: dict[str, float] = {}
        for uid, n in names.items():
            if uid == ua:
                continue
            for cp in self.client.getClosestPoints(bodyA=ua, bodyB=uid, distance=0.0):
                if cp[8] < 0.0:
                    out[n] = max(out.get(n, 0.0), -float(cp[8]))
        return out

    def contact_summary(self, a: str) -> dict[tuple[int, str], float]:
        """Total normal force (N) on each (link of ``a``, other body name) pair in contact."""
        names = {uid: n for n, uid in self._bodies.items()}
        out: dict[tuple[int, str], float] = {}
        for cp in self.client.getContactPoints(bodyA=self.body_id(a)):
            n = names.get(cp[2])
            if n is not None and n != a:
                key = (cp[3], n)
                out[key] = out.get(key, 0.0) + cp[9]
        return out

    # ---------------------------------------------------------------- geometry for rendering
    def shape_parts(self, name: str) -> list[ShapePart]:
        """Visual geometry of every link of a body, as meshes in the links' URDF frames
        (the frames :meth:`link_frame_poses` reports)."""
        c = self.client
        uid = self.body_id(name)
        parts = []
        for vs in c.getVisualShapeData(uid):
            link = vs[1]
            key = (vs[2], tuple(np.round(vs[3], 9)), vs[4], tuple(np.round(vs[5], 9)), tuple(np.round(vs[6], 9)))
            if key not in _PART_CACHE:
                mesh = _shape_mesh(vs[2], vs[3], vs[4])
                if mesh is not None:
                    T = np.eye(4)
                    T[:3, :3] = np.array(c.getMatrixFromQuaternion(vs[6])).reshape(3, 3)
                    T[:3, 3] = vs[5]
                    mesh.apply_transform(T)
                _PART_CACHE[key] = mesh
            mesh = _PART_CACHE[key]
            if mesh is not None:
                parts.append(ShapePart(name, link, mesh, tuple(vs[7]), key))
        return parts

    def link_frame_poses(self, name: str, links) -> list[np.ndarray]:
        """World 4x4 poses of links' URDF frames (link -1 = base)."""
        c = self.client
        uid = self.body_id(name)
        links = list(links)
        rest = [link for link in links if link >= 0]
        states = dict(zip(rest, c.getLinkStates(uid, rest, computeForwardKinematics=True))) if rest else {}
        out = []
        for link in links:
            if link < 0:
                p, q = c.getBasePositionAndOrientation(uid)
                T = _matrix(p, q)
                if uid not in self._com_inv:  # a body's inertial frame never changes
                    dyn = c.getDynamicsInfo(uid, -1)
                    offset = any(abs(x) > 0 for x in dyn[3]) or abs(dyn[4][3]) < 1.0
                    self._com_inv[uid] = np.linalg.inv(_matrix(dyn[3], dyn[4])) if offset else None
                if self._com_inv[uid] is not None:
                    T = T @ self._com_inv[uid]  # COM frame -> base link frame
            else:
                T = _matrix(states[link][4], states[link][5])
            out.append(T)
        return out

    # ---------------------------------------------------------------- PyBullet's own renderer
    def render_tiny(self, width: int, height: int, view: list[float], proj: list[float]):
        """PyBullet TinyRenderer image: (rgb uint8 HxWx3, OpenGL depth buffer HxW, segmentation HxW)."""
        w, h, rgba, depth, seg = self.client.getCameraImage(
            width, height, viewMatrix=view, projectionMatrix=proj, renderer=pb.ER_TINY_RENDERER,
            shadow=0, flags=pb.ER_NO_SEGMENTATION_MASK * 0,
        )
        rgba = np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)
        return rgba[..., :3].copy(), np.asarray(depth, dtype=np.float32).reshape(h, w), np.asarray(seg).reshape(h, w)

    def body_name_of(self, uid: int) -> str | None:
        for n, u in self._bodies.items():
            if u == uid:
                return n
        return None


def _primitive_kwargs(kind: str, dims: tuple[float, ...], visual: bool = False) -> dict:
    length = "length" if visual else "height"  # pybullet names the same thing differently for the two shapes
    if kind == "box":
        return {"shape": pb.GEOM_BOX, "halfExtents": [d / 2 for d in dims]}
    if kind == "cylinder":
        return {"shape": pb.GEOM_CYLINDER, "radius": dims[0], length: dims[1]}
    if kind == "capsule":
        return {"shape": pb.GEOM_CAPSULE, "radius": dims[0], length: dims[1]}
    if kind == "sphere":
        return {"shape": pb.GEOM_SPHERE, "radius": dims[0]}
    raise ValueError(f"unknown primitive kind {kind!r}")


_MESH_CACHE: dict[tuple[str, tuple[float, ...]], trimesh.Trimesh] = {}
_PART_CACHE: dict[tuple, trimesh.Trimesh | None] = {}  # shared, read-only meshes keyed by shape data


def _matrix(p, q) -> np.ndarray:
    """4x4 pose from a position and a unit quaternion (x, y, z, w), PyBullet's order."""
    x, y, z, w = q
    T = np.empty((4, 4))
    T[0] = 1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w), p[0]
    T[1] = 2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w), p[1]
    T[2] = 2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y), p[2]
    T[3] = 0.0, 0.0, 0.0, 1.0
    return T


def _shape_mesh(geom: int, dims, fname) -> trimesh.Trimesh | None:
    if geom == pb.GEOM_BOX:
        return trimesh.creation.box(extents=dims)
    if geom == pb.GEOM_SPHERE:
        return trimesh.creation.icosphere(subdivisions=2, radius=dims[0])
    if geom == pb.GEOM_CYLINDER:
        return trimesh.creation.cylinder(radius=dims[1], height=dims[0], sections=20)
    if geom == pb.GEOM_CAPSULE:
        return trimesh.creation.capsule(radius=dims[1], height=dims[0], count=[10, 10])
    if geom == pb.GEOM_MESH:
        path = fname.decode() if isinstance(fname, bytes) else fname
        if not path or not os.path.exists(path):
            return None
        key = (path, tuple(dims))
        if key not in _MESH_CACHE:
            m = trimesh.load(path, force="mesh", process=False)
            m.apply_scale(dims)
            _MESH_CACHE[key] = m
        return _MESH_CACHE[key].copy()
    return None
