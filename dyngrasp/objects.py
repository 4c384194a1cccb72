"""Object catalogue: the graspable objects the scenes are built from.

Sources:

* ``seen``    -- ``pybullet_data/random_urdfs/000-699``
* ``similar`` -- ``pybullet_data/random_urdfs/700-999``
* ``novel``   -- the other everyday meshes shipped in ``pybullet_data`` (duck, teddy,
  mug, lego, jenga, bunny, ...) plus 24 procedurally generated primitives
* a user folder of ``.urdf`` or ``.obj`` files (``catalogue("path/to/dir")``)

Every object's body frame sits at the centre of its mesh bounding box, so poses are
comparable across sources. Sizes are normalised to everyday graspable objects (the
shortest side 3-5.5 cm, the middle one at most 6.5 cm, the longest at most 11 cm; fixed
per object), masses come from the convex hull volume at 500 kg/m^3 clipped to
[0.03, 0.4] kg. Pure numpy/trimesh: no pybullet.
"""

from __future__ import annotations

import functools
import re
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

__all__ = ["CatalogueObject", "catalogue", "object_names", "get_object", "SPLITS", "pybullet_data_path"]

SPLITS = ("seen", "similar", "novel", "all")
DENSITY = 500.0  # kg/m^3
MASS_RANGE = (0.03, 0.4)  # kg
SIZE_RANGE = (0.03, 0.055)  # shortest side, metres (fixed per object by its name)
MAX_MID, MAX_LONG = 0.065, 0.11  # caps on the middle and longest sides: a Panda grasp fits in any resting pose
FRICTION = 0.8
# random_urdfs meshes that are broken in pybullet_data (found by scanning all 1000: 168 has NaN vertices)
BROKEN_RANDOM_URDFS = frozenset({168})

# (file relative to pybullet_data, display name); visual meshes with watertight-enough geometry
_EVERYDAY = [
    ("duck_vhacd.obj", "duck"),
    ("teddy2_VHACD_CHs.obj", "teddy"),
    ("objects/mug.obj", "mug"),
    ("lego/lego.obj", "lego"),
    ("jenga/jenga.obj", "jenga"),
    ("bunny.obj", "bunny"),
    ("cube.obj", "cube"),
    ("soccerball.obj", "ball"),
    ("sphere_smooth.obj", "sphere"),
]


def pybullet_data_path() -> Path:
    """Folder of the meshes shipped with pybullet (`pybullet_data`), located without importing pybullet."""
    import importlib.util

    spec = importlib.util.find_spec("pybullet_data")
    if spec is None or spec.origin is None:
        raise ImportError("pybullet_data is not installed (it ships with the `pybullet` package)")
    return Path(spec.origin).parent


def _unit_hash(name: str) -> float:
    """Deterministic number in [0, 1) from a name (stable across runs and machines)."""
    return (zlib.crc32(name.encode()) % 10_000) / 10_000.0


@dataclass(frozen=True)
class CatalogueObject:
    """One graspable object.

    kind: ``mesh`` (an OBJ file scaled by ``scale``), ``urdf`` (loaded as written),
    or a primitive ``box`` / ``cylinder`` / ``sphere`` / ``capsule`` with ``dims`` in
    metres (box: full sizes x, y, z; cylinder/capsule: radius, length; sphere: radius).
    ``offset`` is the mesh-frame point (m, after scaling) that becomes the body origin.
    """

    name: str
    split: str
    kind: str
    path: str = ""
    scale: float = 1.0
    dims: tuple[float, ...] = ()
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mass: float = 0.1
    friction: float = FRICTION
    rgba: tuple[float, float, float, float] = (0.6, 0.6, 0.6, 1.0)
    extents: tuple[float, float, float] = field(default=(0.0, 0.0, 0.0))

    def mesh(self) -> trimesh.Trimesh:
        """Triangle mesh in the body frame (metres). For ``urdf`` objects, the first collision mesh."""
        return _mesh_cached(self).copy()


@functools.lru_cache(maxsize=4096)
def _mesh_cached(obj: CatalogueObject) -> trimesh.Trimesh:
    if obj.kind == "mesh":
        m = _load_obj(obj.path)
        m.apply_scale(obj.scale)
        m.apply_translation(-np.asarray(obj.offset))
        return m
    if obj.kind == "urdf":
        return _urdf_mesh(Path(obj.path))
    return _primitive_mesh(obj.kind, obj.dims)


def _load_obj(path: str) -> trimesh.Trimesh:
    m = trimesh.load(path, force="mesh", process=False)
    if not isinstance(m, trimesh.Trimesh) or len(m.faces) == 0:
        raise ValueError(f"{path}: no triangles in this mesh file")
    if not np.isfinite(m.vertices).all():
        raise ValueError(f"{path}: mesh has non-finite vertices")
    return m


def _primitive_mesh(kind: str, dims: tuple[float, ...]) -> trimesh.Trimesh:
    if kind == "box":
        return trimesh.creation.box(extents=dims)
    if kind == "cylinder":
        return trimesh.creation.cylinder(radius=dims[0], height=dims[1], sections=24)
    if kind == "capsule":
        return trimesh.creation.capsule(radius=dims[0], height=dims[1], count=[12, 12])
    if kind == "sphere":
        return trimesh.creation.icosphere(subdivisions=2, radius=dims[0])
    raise ValueError(f"unknown primitive kind {kind!r}")


def _urdf_mesh(urdf: Path) -> trimesh.Trimesh:
    text = urdf.read_text()
    col = re.search(r"<collision>.*?</collision>", text, re.S)
    block = col.group(0) if col else text
    mesh = re.search(r'<mesh\s+filename="([^"]+)"(?:\s+scale="([^"]+)")?', block)
    if mesh:
        m = _load_obj(str(urdf.parent / mesh.group(1)))
        if mesh.group(2):
            m.apply_scale([float(s) for s in mesh.group(2).split()])
        return m
    box = re.search(r'<box\s+size="([^"]+)"', block)
    if box:
        return trimesh.creation.box(extents=[float(s) for s in box.group(1).split()])
    cyl = re.search(r'<cylinder\s+length="([^"]+)"\s+radius="([^"]+)"', block)
    if cyl:
        return trimesh.creation.cylinder(radius=float(cyl.group(2)), height=float(cyl.group(1)))
    sph = re.search(r'<sphere\s+radius="([^"]+)"', block)
    if sph:
        return trimesh.creation.icosphere(radius=float(sph.group(1)))
    raise ValueError(f"{urdf}: found no collision mesh, box, cylinder or sphere")


def _mass_from(mesh: trimesh.Trimesh) -> float:
    vol = float(mesh.convex_hull.volume)
    return float(np.clip(DENSITY * vol, *MASS_RANGE))


def _normalised_mesh_object(name: str, split: str, path: Path, rgba) -> CatalogueObject:
    raw = _load_obj(str(path))
    lo, hi = raw.bounds
    ext = np.sort(hi - lo)
    target = SIZE_RANGE[0] + (SIZE_RANGE[1] - SIZE_RANGE[0]) * _unit_hash(name)
    scale = float(min(target / ext[0], MAX_MID / ext[1], MAX_LONG / ext[2]))
    centre = tuple(float(c) for c in (lo + hi) / 2 * scale)
    obj = CatalogueObject(name=name, split=split, kind="mesh", path=str(path), scale=scale, offset=centre, rgba=rgba)
    m = obj.mesh()
    ext = tuple(float(e) for e in m.extents)
    return CatalogueObject(**{**obj.__dict__, "mass": _mass_from(m), "extents": ext})


def _rgba_from_urdf(urdf: Path) -> tuple[float, float, float, float]:
    m = re.search(r'<color\s+rgba="([^"]+)"', urdf.read_text())
    if not m:
        return (0.6, 0.6, 0.6, 1.0)
    vals = tuple(float(v) for v in m.group(1).split())
    return vals[:3] + (1.0,)  # type: ignore[return-value]


def _random_urdf(i: int, split: str) -> CatalogueObject:
    d = pybullet_data_path() / "random_urdfs" / f"{i:03d}"
    return _normalised_mesh_object(f"random_{i:03d}", split, d / f"{i:03d}.obj", _rgba_from_urdf(d / f"{i:03d}.urdf"))


def _palette(h: float) -> tuple[float, float, float, float]:
    import colorsys

    r, g, b = colorsys.hsv_to_rgb(h, 0.65, 0.85)
    return (r, g, b, 1.0)


def _novel() -> list[CatalogueObject]:
    root = pybullet_data_path()
    out = [
        _normalised_mesh_object(name, "novel", root / rel, _palette(_unit_hash(name)))
        for rel, name in _EVERYDAY
        if (root / rel).exists()
    ]
    rng = np.random.default_rng(20241)  # fixed: the procedural set is part of the benchmark definition
    kinds = ["box", "cylinder", "capsule", "box", "cylinder", "sphere"]
    for i in range(24):
        kind = kinds[i % len(kinds)]
        if kind == "box":
            dims = tuple(float(x) for x in np.sort(rng.uniform(0.02, 0.08, 3))[::-1][[1, 2, 0]])
        elif kind in ("cylinder", "capsule"):
            dims = (float(rng.uniform(0.012, 0.03)), float(rng.uniform(0.03, 0.08)))
        else:
            dims = (float(rng.uniform(0.02, 0.032)),)
        name = f"proc_{kind}_{i:02d}"
        m = _primitive_mesh(kind, dims)
        out.append(
            CatalogueObject(
                name=name, split="novel", kind=kind, dims=dims, mass=_mass_from(m),
                rgba=_palette(rng.uniform()), extents=tuple(float(e) for e in m.extents),
            )
        )
    return out


def _user_folder(path: Path) -> list[CatalogueObject]:
    if not path.exists():
        raise FileNotFoundError(f"object folder {str(path)!r} does not exist")
    if not path.is_dir():
        raise NotADirectoryError(f"objects={str(path)!r} is not a folder of .urdf/.obj files")
    files = sorted(list(path.rglob("*.urdf")) + list(path.rglob("*.obj")))
    # an OBJ referenced by a URDF in the same folder belongs to that URDF
    urdf_stems = {f.parent for f in files if f.suffix == ".urdf"}
    out = []
    for f in files:
        name = f"user_{f.relative_to(path).with_suffix('').as_posix().replace('/', '_')}"
        if f.suffix == ".urdf":
            m = _urdf_mesh(f)
            out.append(
                CatalogueObject(
                    name=name, split="user", kind="urdf", path=str(f), mass=_mass_from(m),
                    rgba=_rgba_from_urdf(f), extents=tuple(float(e) for e in m.extents),
                )
            )
        elif f.parent not in urdf_stems:
            raw = _load_obj(str(f))
            lo, hi = raw.bounds
            obj = CatalogueObject(
                name=name, split="user", kind="mesh", path=str(f), scale=1.0,
                offset=tuple(float(c) for c in (lo + hi) / 2), rgba=_palette(_unit_hash(name)),
            )
            m = obj.mesh()
            ext = tuple(float(e) for e in m.extents)
            out.append(CatalogueObject(**{**obj.__dict__, "mass": _mass_from(m), "extents": ext}))
    if not out:
        raise ValueError(f"object folder {str(path)!r} holds no .urdf or .obj files")
    return out


@functools.lru_cache(maxsize=1)
def _novel_by_name() -> dict[str, CatalogueObject]:
    return {o.name: o for o in _novel()}


def object_names(split: str) -> list[str]:
    """Names of the objects in a split (cheap: no mesh is loaded)."""
    if split == "seen":
        return [f"random_{i:03d}" for i in range(0, 700) if i not in BROKEN_RANDOM_URDFS]
    if split == "similar":
        return [f"random_{i:03d}" for i in range(700, 1000) if i not in BROKEN_RANDOM_URDFS]
    if split == "novel":
        return list(_novel_by_name())
    if split == "all":
        return object_names("seen") + object_names("similar") + object_names("novel")
    raise ValueError(f"unknown split {split!r}; expected one of {', '.join(SPLITS)}")


@functools.lru_cache(maxsize=2048)
def get_object(name: str) -> CatalogueObject:
    """One catalogue object by name (``random_042``, ``duck``, ``proc_box_00``, ...)."""
    m = re.fullmatch(r"random_(\d{3})", name)
    if m:
        i = int(m.group(1))
        return _random_urdf(i, "seen" if i < 700 else "similar")
    novel = _novel_by_name()
    if name in novel:
        return novel[name]
    raise KeyError(f"no catalogue object named {name!r}")


def catalogue(source: str = "seen") -> list[CatalogueObject]:
    """Objects of a split (``seen``, ``similar``, ``novel``, ``all``) or of a user folder path."""
    if source in SPLITS:
        return [get_object(n) for n in object_names(source)]
    looks_like_path = "/" in source or "\\" in source or source.startswith(".") or Path(source).exists()
    if not looks_like_path:
        raise ValueError(f"objects={source!r}: expected one of {', '.join(SPLITS)} or a folder path")
    return _user_folder(Path(source).expanduser())
