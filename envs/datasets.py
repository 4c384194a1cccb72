"""Fixed RGB-D test scenes for offline grasp-detection benchmarks (GraspNet-style AP).

A test scene is one ``ClutterGrasp-v0`` reset (6-12 objects of one split dropped in the
50 x 50 cm workspace and settled) seen by ``views`` cameras around the workspace, with the
robot removed from the images. Everything is deterministic from ``(split, scene_index)``:
the env seed and the camera poses come from a hash of both, the table is the env's fixed
table (top plane at world z = 0).

Scene dict (all world-frame quantities in metres, camera frames OpenCV-style):

* ``rgb`` uint8 (V, H, W, 3), ``depth`` float32 (V, H, W) (m, 0 = no reading),
  ``seg`` int16 (V, H, W): index into ``object_names`` per pixel, -1 for table/background
* ``K`` (V, 3, 3) intrinsics, ``T_world_cam`` (V, 4, 4) camera poses
* ``object_names`` (M,) body names (``object_<i>``), ``object_catalogue`` (M,) catalogue
  names (:func:`dyngrasp.objects.get_object`), ``T_world_obj`` (M, 4, 4) object poses
* ``T_world_table`` (4, 4): the table frame (z up, origin on the top plane at the workspace centre)
* ``split`` (str), ``index`` (int), ``seed`` (int), ``width``/``height`` (int)

Determinism: the same code gives bit-identical scenes (tested); the physics depends on the env and
catalogue code, so the cache is keyed by :func:`scene_fingerprint`.

:class:`TestSet` generates scenes on demand and caches them as compressed ``.npz`` files
under the platformdirs user cache (``$DYNGRASP_CACHE`` overrides the root). No torch here.
"""

from __future__ import annotations

import functools
import os
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from dyngrasp.geometry import intrinsics_from_fov, look_at, pose_to_matrix

__all__ = ["build_test_scene", "TestSet", "scene_seed", "scene_fingerprint", "cache_root", "folder_hash",
           "TEST_SPLITS", "VAL_SPLIT", "USER_SPLIT", "FORMAT_VERSION", "render_clutter_scene"]

TEST_SPLITS = ("seen", "similar", "novel")
#: validation scenes for tuning (seen objects, env seed VAL_SEED + i, the test cameras): never the test scenes,
#: never the training scenes (env seeds 10000 + i of :func:`dyngrasp.rngnet.data.build_dataset`)
VAL_SPLIT = "val"
#: the split of a user's folder of objects (``TestSet("user", objects=FOLDER)``), cached under the folder's hash
USER_SPLIT = "user"
VAL_SEED = 20_000
FORMAT_VERSION = 1  # bump when the scene content changes: old cache files are then ignored
WIDTH, HEIGHT, FOV_Y_DEG = 640, 360, 50.0
NEAR, FAR = 0.05, 3.0  # m
DISTANCE_RANGE = (0.5, 0.9)  # m, camera to workspace centre
ELEVATION_RANGE = (35.0, 75.0)  # degrees above the table plane
AZIMUTH_JITTER_DEG = 15.0
TARGET_JITTER = 0.03  # m, look-at point around the workspace centre (x, y)


def _check_split(split: str) -> None:
    if split not in (*TEST_SPLITS, VAL_SPLIT):
        raise ValueError(f"unknown test split {split!r}; expected one of {', '.join(TEST_SPLITS)} or {VAL_SPLIT}")


def scene_seed(split: str, scene_index: int) -> int:
    """Env seed of a test scene: a stable hash of split and index (same on every machine); for the
    validation split ``VAL_SEED + scene_index``."""
    if split == VAL_SPLIT:
        return VAL_SEED + int(scene_index)
    return zlib.crc32(f"dyngrasp-testset/{split}/{int(scene_index)}".encode()) & 0x7FFFFFFF


# the code and data that define a scene: a change to any of them changes the cached scenes' key
_SOURCES = ("sim.py", "core.py", "robot.py", "render.py", "camera.py", "config.py", "scenes.py", "datasets.py",
            "tasks/base.py", "tasks/clutter.py")


def scene_fingerprint() -> str:
    """Short hash of what defines the test scenes: the env sources (sim, robot, renderer, clutter task,
    this module), ``clutter.yaml``, the object catalogue (``dyngrasp/objects.py``, ``shape_families.py``,
    ``geometry.py``), the pixel convention (``pointcloud.py``) and the pybullet version. Cached scenes live under
    it, so edits there never pair stale images with new meshes."""
    import hashlib
    from importlib import metadata

    import dyngrasp
    from envs.config import config_dir

    h = hashlib.sha1(f"format {FORMAT_VERSION}; pybullet {metadata.version('pybullet')}".encode())
    here = Path(__file__).parent
    pkg = Path(dyngrasp.__file__).parent
    for f in [here / s for s in _SOURCES] + [config_dir() / "clutter.yaml", pkg / "objects.py",
                                             pkg / "shape_families.py", pkg / "geometry.py", pkg / "pointcloud.py"]:
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:10]


def cache_root() -> Path:
    """Root of the test-set cache: ``$DYNGRASP_CACHE`` or the platformdirs user cache of dyngrasp."""
    env = os.environ.get("DYNGRASP_CACHE")
    if env:
        return Path(env).expanduser()
    import platformdirs

    return Path(platformdirs.user_cache_dir("dyngrasp"))


def _camera_poses(rng: np.random.Generator, centre: np.ndarray, views: int) -> list[np.ndarray]:
    """T_world_cam of ``views`` cameras on different azimuths, looking at the workspace centre."""
    base = rng.uniform(0.0, 2.0 * np.pi)
    out = []
    for k in range(views):
        az = base + 2.0 * np.pi * k / views + np.deg2rad(rng.uniform(-AZIMUTH_JITTER_DEG, AZIMUTH_JITTER_DEG))
        el = np.deg2rad(rng.uniform(*ELEVATION_RANGE))
        dist = rng.uniform(*DISTANCE_RANGE)
        target = centre + np.array([*rng.uniform(-TARGET_JITTER, TARGET_JITTER, 2), 0.0])
        eye = target + dist * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        out.append(look_at(eye, target))
    return out


def build_test_scene(split: str, scene_index: int, views: int = 4, width: int = WIDTH,
                     height: int = HEIGHT, objects: str | os.PathLike | None = None) -> dict[str, Any]:
    """Build test scene ``scene_index`` of ``split`` (``seen``/``similar``/``novel``/``val``; see the module doc),
    or with ``objects`` (a folder of ``.urdf``/``.obj`` files) scene ``scene_index`` of that folder's split
    ``user`` (:data:`USER_SPLIT`)."""
    if objects is not None:
        if split != USER_SPLIT:
            raise ValueError(f"a folder of objects makes split {USER_SPLIT!r}, not {split!r}")
    else:
        _check_split(split)
    if views < 1:
        raise ValueError(f"views must be >= 1, got {views}")
    seed = scene_seed(split, scene_index)
    source = str(objects) if objects is not None else "seen" if split == VAL_SPLIT else split
    scene = render_clutter_scene(source, seed, lambda rng, centre: _camera_poses(rng, centre, views), width, height)
    scene.update(split=split, index=int(scene_index))
    return scene


def folder_hash(folder: str | os.PathLike) -> str:
    """Short sha1 of a folder's content: every file's path inside it and its bytes (hidden files skipped), so a
    cached scene of a folder is rebuilt when any mesh, URDF or texture changes. The bytes are read once per
    :func:`dyngrasp.objects.folder_signature` (sizes and mtimes), not once per scene."""
    from dyngrasp.objects import folder_signature

    root = Path(folder).expanduser()
    if not root.is_dir():
        raise NotADirectoryError(f"objects={str(folder)!r} is not a folder of .urdf/.obj files")
    return _content_hash(str(root.resolve()), folder_signature(root))


@functools.lru_cache(maxsize=8)
def _content_hash(root: str, signature: tuple[tuple[str, int, int], ...]) -> str:
    import hashlib

    h = hashlib.sha1()
    for rel, _, _ in signature:
        h.update(rel.encode() + b"\0")
        h.update((Path(root) / rel).read_bytes())
    return h.hexdigest()[:12]


def render_clutter_scene(objects: str | list[str], seed: int,
                         camera_poses: Callable[[np.random.Generator, np.ndarray], list[np.ndarray]],
                         width: int = WIDTH, height: int = HEIGHT, fov_y_deg: float = FOV_Y_DEG) -> dict[str, Any]:
    """One settled ``ClutterGrasp-v0`` reset (env seed ``seed``) rendered without the robot.

    objects: a catalogue split name, or a list of catalogue object names to draw from.
    camera_poses(rng, workspace_centre) -> list of T_world_cam; ``rng`` is seeded from ``seed``.
    Returns the scene dict of the module doc (``split`` is the objects' source, ``index`` -1)."""
    import gymnasium as gym

    import envs  # noqa: F401  (registers the ids)

    env = gym.make("ClutterGrasp-v0", obs_mode="state", objects=objects if isinstance(objects, str) else "seen",
                   camera={"width": min(width, 160), "height": min(height, 90)},
                   clutter={"spawn": "drop"})  # the rule the published test scenes were made with
    try:
        u = env.unwrapped
        if not isinstance(objects, str):
            if not objects:
                raise ValueError("objects: empty list of catalogue names")
            u.task.set_object_pool(list(objects))
        env.reset(seed=seed)
        renderer = u.renderer
        renderer.remove_body(u.robot.name)
        names = list(u.task.objects)
        catalogue_names = [u.task.objects[n].name for n in names]
        T_world_obj = np.stack([pose_to_matrix(*u.sim.get_pose(n)) for n in names]) if names else np.zeros((0, 4, 4))
        centre = np.array([*u.cfg.scene.centre, 0.0])
        rng = np.random.default_rng(seed)
        K = intrinsics_from_fov(width, height, fov_y_deg)
        poses = camera_poses(rng, centre)
        rgb, depth, seg = [], [], []
        for T in poses:
            r = renderer.render(K, T, width, height, NEAR, FAR)
            lut = np.full(len(r.labels) + 1, -1, dtype=np.int16)  # the last entry serves seg == -1
            for j, lab in enumerate(r.labels):
                body = lab.split(":")[0]
                if body in names:
                    lut[j] = names.index(body)
            rgb.append(r.rgb)
            depth.append(r.depth.astype(np.float32))
            seg.append(lut[r.seg])
    finally:
        env.close()
    T_world_table = np.eye(4)
    T_world_table[:3, 3] = centre
    views = len(poses)
    return {
        "rgb": np.stack(rgb), "depth": np.stack(depth), "seg": np.stack(seg),
        "K": np.repeat(K[None], views, axis=0), "T_world_cam": np.stack(poses),
        "object_names": np.array(names, dtype=str), "object_catalogue": np.array(catalogue_names, dtype=str),
        "T_world_obj": T_world_obj, "T_world_table": T_world_table,
        "split": objects if isinstance(objects, str) else "list", "index": -1, "seed": int(seed),
        "width": int(width), "height": int(height),
    }


def _from_npz(data: Any) -> dict[str, Any]:
    out = {k: data[k] for k in data.files}
    for k in ("split",):
        out[k] = str(out[k])
    for k in ("index", "seed", "width", "height"):
        out[k] = int(out[k])
    return out


class TestSet:
    """The first ``scenes`` test scenes of a split, generated on demand and cached as ``.npz``.

    ``root`` defaults to :func:`cache_root`; files live in ``root/testsets/v<FORMAT_VERSION>-<fingerprint>/<split>/``
    (:func:`scene_fingerprint`: a code change that alters the scenes gets a fresh folder). With ``objects`` (a
    folder of ``.urdf``/``.obj`` files, split ``user``) the scenes are drawn from that folder, under
    ``.../user-<folder_hash>/``: editing a file of the folder gets fresh scenes too.
    ``ts[i]`` returns the scene dict of scene ``i``; :meth:`prepare` builds all missing ones
    with a progress bar.
    """

    __test__ = False  # not a pytest test class

    def __init__(self, split: str, root: str | Path | None = None, scenes: int = 30, views: int = 4,
                 width: int = WIDTH, height: int = HEIGHT, objects: str | os.PathLike | None = None) -> None:
        if objects is None:
            _check_split(split)
        elif split != USER_SPLIT:
            raise ValueError(f"a folder of objects makes split {USER_SPLIT!r}, not {split!r}")
        if scenes < 1:
            raise ValueError(f"scenes must be >= 1, got {scenes}")
        self.split, self.scenes, self.views, self.width, self.height = split, int(scenes), int(views), width, height
        self.objects = None if objects is None else str(Path(objects).expanduser().resolve())
        base = Path(root).expanduser() if root is not None else cache_root()
        code = scene_fingerprint()
        leaf = split
        if self.objects is not None:
            from dyngrasp.objects import catalogue

            catalogue(self.objects)  # checks every file, and names the objects for the judge (get_object)
            leaf = f"{USER_SPLIT}-{folder_hash(self.objects)}"
        self.fingerprint = code if self.objects is None else f"{code}/{leaf}"
        self.dir = base / "testsets" / f"v{FORMAT_VERSION}-{code}" / leaf

    def __len__(self) -> int:
        return self.scenes

    def path(self, i: int) -> Path:
        """Cache file of scene ``i``."""
        return self.dir / f"scene_{i:04d}_{self.width}x{self.height}_{self.views}v.npz"

    def __getitem__(self, i: int) -> dict[str, Any]:
        if not 0 <= i < self.scenes:
            raise IndexError(f"scene index {i} out of range [0, {self.scenes})")
        p = self.path(i)
        if p.exists():
            try:
                with np.load(p, allow_pickle=False) as data:
                    return _from_npz(data)
            except (OSError, ValueError, KeyError, EOFError):
                p.unlink(missing_ok=True)  # a truncated or stale file: rebuild it
        scene = build_test_scene(self.split, i, self.views, self.width, self.height, objects=self.objects)
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_name(f".{p.stem}.{os.getpid()}.tmp.npz")
        np.savez_compressed(tmp, **scene)
        tmp.replace(p)
        return scene

    def __iter__(self) -> Iterator[dict[str, Any]]:
        for i in range(self.scenes):
            yield self[i]

    def prepare(self, progress: bool = True) -> None:
        """Build and cache every scene not cached yet (progress bar on stderr)."""
        import sys

        from tqdm import tqdm

        missing = [i for i in range(self.scenes) if not self.path(i).exists()]
        for i in tqdm(missing, desc=f"test set {self.split}", unit="scene", disable=not progress or not missing,
                      file=sys.stderr, dynamic_ncols=True):
            self[i]
