"""Ray-cast RGB-D renderer (Embree through embreex), fast on a laptop CPU without a GPU.

Each link's visual mesh gets its own Embree scene in its own frame; per frame,
only the pixels inside the projected convex hull of a moving part are cast, with the
rays moved into that part's frame, so nothing is rebuilt. Static parts are cast
once per camera pose and cached. Colour is the part's flat colour with Lambert
shading. Depth is exact (z along the optical axis, metres) for the visual
geometry; the Panda's visuals are its collision meshes (see ``robot.light_panda_urdf``).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np
from embreex import rtcore_scene as rtcs
from embreex.mesh_construction import TriangleMesh

from dyngrasp.geometry import invert_transform
from dyngrasp.pointcloud import rays

from .sim import ShapePart, Sim

__all__ = ["RaycastRenderer", "RenderResult"]

_LIGHT = np.array([0.3, 0.2, 0.93]) / np.linalg.norm([0.3, 0.2, 0.93])
_AMBIENT = 0.45
_BACKGROUND = np.array([200, 205, 215], dtype=np.uint8)
_POOL: ThreadPoolExecutor | None = None
_SMALL_BOX = 4096  # pixels: a moving part whose projected box is smaller is cast over the whole box


def _pool() -> ThreadPoolExecutor:
    global _POOL
    if _POOL is None:
        _POOL = ThreadPoolExecutor(max_workers=2)
    return _POOL


@dataclass
class RenderResult:
    """rgb uint8 HxWx3; depth float32 HxW (m, 0 = no hit); seg int32 HxW (index into ``labels``, -1 none)."""

    rgb: np.ndarray
    depth: np.ndarray
    seg: np.ndarray
    labels: list[str]


_GEOMETRY: dict[tuple, tuple] = {}  # (Embree scene, hull vertices) by shape key, shared by all renderers


def _geometry(part: ShapePart) -> tuple:
    key = part.key or (id(part.mesh),)
    if key not in _GEOMETRY:
        scene = rtcs.EmbreeScene()
        TriangleMesh(scene, np.asarray(part.mesh.triangles, dtype=np.float32))
        hull = part.mesh.convex_hull.vertices if len(part.mesh.vertices) > 8 else part.mesh.vertices
        _GEOMETRY[key] = (scene, np.asarray(hull, dtype=float))
    return _GEOMETRY[key]


class _Part:
    def __init__(self, part: ShapePart, static: bool) -> None:
        self.body, self.link, self.key = part.body, part.link, part.key
        self.static = static
        self.scene, self.hull = _geometry(part)
        self.rgb = np.asarray(part.rgba[:3], dtype=float)
        self.last: tuple | None = None  # (camera and pose key, pixel indices, cast result) of the last frame


class RaycastRenderer:
    """Renders the bodies registered with :meth:`add_body` from any pinhole camera."""

    def __init__(self, sim: Sim) -> None:
        self.sim = sim
        self._parts: list[_Part] = []
        self._static_cache: dict[tuple, tuple] = {}
        self._dirs: dict[tuple, np.ndarray] = {}

    def clear(self) -> None:
        self._parts.clear()

    def add_body(self, name: str, static: bool = False, rgba=None) -> None:
        """Register a body's links; ``static`` bodies must never move (they are cached)."""
        for p in self.sim.shape_parts(name):
            if rgba is not None:
                p.rgba = tuple(rgba)
            self._parts.append(_Part(p, static))

    def remove_body(self, name: str) -> None:
        self._parts = [p for p in self._parts if p.body != name]

    @property
    def labels(self) -> list[str]:
        return [f"{p.body}:{p.link}" for p in self._parts]

    def _camera_dirs(self, K: np.ndarray, width: int, height: int) -> np.ndarray:
        """(H W, 3) float32 rays through the pixel centres (:func:`dyngrasp.pointcloud.rays`, the one pixel
        convention), row-major; z = 1, so Embree's t is the depth along z."""
        key = (width, height, *np.round(K.ravel(), 6))
        if key not in self._dirs:
            self._dirs[key] = rays(K, (height, width)).reshape(-1, 3).astype(np.float32)
        return self._dirs[key]

    def render(self, K: np.ndarray, T_world_cam: np.ndarray, width: int, height: int, near: float = 0.01,
               far: float = 10.0) -> RenderResult:
        """RGB-D image of the registered bodies from an OpenCV camera (K, T_world_cam)."""
        dirs = self._camera_dirs(K, width, height)
        n = width * height
        poses = self._poses()
        static = [i for i, p in enumerate(self._parts) if p.static]
        key = (width, height, near, *np.round(K.ravel(), 6), *np.round(T_world_cam.ravel(), 9),
               *[(self._parts[i].key, self._parts[i].rgb.tobytes(), np.round(poses[i], 9).tobytes()) for i in static])
        if key not in self._static_cache:
            z = np.full(n, np.inf, dtype=np.float32)  # Embree's distances are float32 anyway
            seg = np.full(n, -1, dtype=np.int32)
            nrm = np.zeros((n, 3))
            for i in static:
                self._cast(i, self._parts[i], poses[i], T_world_cam, K, dirs, width, height, near, z, seg, nrm)
            rgb = self._shade(seg, nrm, np.isfinite(z))
            if len(self._static_cache) >= 4:
                self._static_cache.pop(next(iter(self._static_cache)))
            # static part indices are stored by position among the static parts, so the cache survives resets
            self._static_cache[key] = (z, seg, rgb, static)
        z0, seg0, rgb0, static0 = self._static_cache[key]
        if static0 == static:
            seg = seg0.copy()
        else:
            remap = np.full(len(self._parts) + 1, -1, dtype=np.int32)
            remap[np.asarray(static0, dtype=int)] = np.asarray(static, dtype=int)
            seg = remap[seg0]
        z = z0.copy()
        if getattr(self, "_nrm", None) is None or len(self._nrm) != n:
            self._nrm = np.empty((n, 3))  # only pixels a moving part claims this frame are read back
        nrm = self._nrm
        jobs = []
        cam_key = (width, height, near, K.tobytes(), T_world_cam.tobytes())
        for i, p in enumerate(self._parts):
            if not p.static:
                # a part that has not moved relative to the camera (a resting object) reuses its last cast
                part_key = (cam_key, poses[i].tobytes())
                if p.last is not None and p.last[0] == part_key:
                    jobs.append((i, p.last[1], p.last[2]))
                    continue
                rays = self._rays(p, poses[i], T_world_cam, K, dirs, width, height, near)
                p.last = None
                if rays is not None:
                    jobs.append((i, rays[0], _pool().submit(self._run, p.scene, rays[1], rays[2])))
                    p.last = (part_key, rays[0], jobs[-1][2])
        touched = np.zeros(n, dtype=bool)
        for i, idx, res in jobs:  # merged in part order: the image does not depend on thread timing
            if not isinstance(res, tuple):
                res = res.result()
                self._parts[i].last = (self._parts[i].last[0], idx, res)
            sel = self._merge(i, idx, *res, poses[i], near, z, seg, nrm)
            if sel is not None:
                touched[sel] = True
        rgb = rgb0.copy()
        dyn = np.flatnonzero(touched)
        if dyn.size:
            rgb[dyn] = self._shade(seg[dyn], nrm[dyn], np.ones(dyn.size, bool))
        far_px = ~(z <= far)  # also true for inf (no hit)
        z[far_px] = 0.0
        seg[far_px] = -1
        rgb[far_px] = _BACKGROUND
        return RenderResult(rgb.reshape(height, width, 3), z.reshape(height, width), seg.reshape(height, width),
                            self.labels)

    def _poses(self) -> list[np.ndarray]:
        by_body: dict[str, list[int]] = {}
        for p in self._parts:
            by_body.setdefault(p.body, []).append(p.link)
        cache: dict[tuple[str, int], np.ndarray] = {}
        for body, links in by_body.items():
            uniq = sorted(set(links))
            for link, T in zip(uniq, self.sim.link_frame_poses(body, uniq)):
                cache[(body, link)] = T
        return [cache[(p.body, p.link)] for p in self._parts]

    def _rays(self, p: _Part, T_world_part, T_world_cam, K, dirs, width, height, near):
        """Pixels that may see part ``p`` and their rays in the part's frame, or None."""
        T_cam_part = invert_transform(T_world_cam) @ T_world_part
        hull_cam = p.hull @ T_cam_part[:3, :3].T + T_cam_part[:3, 3]
        if (hull_cam[:, 2] <= near).all():
            return None
        if (hull_cam[:, 2] <= near).any():
            idx = np.arange(width * height)
        else:
            uv = hull_cam[:, :2] / hull_cam[:, 2:3] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
            lo = np.maximum(np.floor(uv.min(0)).astype(int) - 1, 0)
            hi = np.minimum(np.ceil(uv.max(0)).astype(int) + 1, [width, height])
            if (hi <= lo).any():
                return None
            bw, bh = hi - lo
            if bw * bh <= _SMALL_BOX:  # a small part: casting its whole box is cheaper than masking it
                idx = ((np.arange(lo[1], hi[1]) * width)[:, None] + np.arange(lo[0], hi[0])[None, :]).ravel()
            else:
                mask = np.zeros((bh, bw), np.uint8)
                hull2d = cv2.convexHull(np.round((uv - lo) * 4).astype(np.int32))
                cv2.fillConvexPoly(mask, hull2d, 1, lineType=cv2.LINE_8, shift=2)
                mask = cv2.dilate(mask, np.ones((3, 3), np.uint8))
                vv, uu = np.nonzero(mask)
                idx = (vv + lo[1]) * width + (uu + lo[0])
            if idx.size == 0:
                return None
        T_part_cam = invert_transform(T_world_part) @ T_world_cam
        d = dirs[idx] @ T_part_cam[:3, :3].T.astype(np.float32)
        o = np.broadcast_to(T_part_cam[:3, 3].astype(np.float32), d.shape).copy()
        return idx, o, d

    @staticmethod
    def _run(scene, o: np.ndarray, d: np.ndarray):
        r = scene.run(o, d, None, "INTERSECT", 1)  # releases the GIL: parts are cast in parallel
        return r["tfar"], r["Ng"], r["primID"]

    def _cast(self, i, p: _Part, T_world_part, T_world_cam, K, dirs, width, height, near, z, seg, nrm):
        rays = self._rays(p, T_world_part, T_world_cam, K, dirs, width, height, near)
        if rays is None:
            return None
        return self._merge(i, rays[0], *self._run(p.scene, rays[1], rays[2]), T_world_part, near, z, seg, nrm)

    @staticmethod
    def _merge(i, idx, t, ng, prim, T_world_part, near, z, seg, nrm):
        closer = (prim >= 0) & (t < z[idx]) & (t > near)
        if not closer.any():
            return None
        sel = idx[closer]
        z[sel] = t[closer]
        seg[sel] = i
        nrm[sel] = ng[closer] @ T_world_part[:3, :3].T
        return sel

    def _shade(self, seg: np.ndarray, nrm: np.ndarray, hit: np.ndarray) -> np.ndarray:
        colours = np.array([p.rgb for p in self._parts] + [[0.0, 0.0, 0.0]])
        base = colours[seg]  # seg == -1 indexes the trailing black row
        norm = np.sqrt(np.einsum("ij,ij->i", nrm, nrm))
        lam = np.abs(nrm @ _LIGHT) / np.maximum(norm, 1e-12)
        shade = _AMBIENT + (1.0 - _AMBIENT) * lam
        rgb = np.clip(base * shade[:, None] * 255.0, 0, 255).astype(np.uint8)
        rgb[~hit] = _BACKGROUND
        return rgb
