"""Object catalogue: the graspable objects the scenes are built from.

Sources:

* ``seen``    -- ``pybullet_data/random_urdfs/000-699``
* ``similar`` -- ``pybullet_data/random_urdfs/700-999``
* ``novel``   -- shapes absent from training, by family (:func:`family_of`, ``NOVEL_FAMILIES``):
  ``everyday``, the other meshes shipped in ``pybullet_data`` (duck, teddy, mug, lego, jenga,
  bunny, ...); ``primitive``, 24 procedural boxes, cylinders, capsules and spheres
  (``proc_*``); and the concave and thin household-like families of
  :mod:`dyngrasp.shape_families` (``mug_00``, ``bowl_03``, ``plate_*``, ``thin_box_*``,
  ``tool_*``, ``l_shape_*``, ``t_shape_*``, ``ring_05``, ...): ``compound`` objects of
  convex parts
* a user folder of ``.urdf`` or ``.obj`` files (``catalogue("path/to/dir")``)

Every object's body frame sits at the centre of its mesh bounding box, so poses are
comparable across sources; the body origin is also its centre of mass in the simulation.
Sizes of the meshes are normalised to everyday graspable objects (the shortest side
3-5.5 cm, the middle one at most 6.5 cm, the longest at most 11 cm; fixed per object),
masses come from the convex hull volume at 500 kg/m^3 clipped to [0.03, 0.4] kg. The
shape families keep their own sizes (plates and thin boxes stay thin) and masses (the
material volume of the parts times a per-family density, clipped to the same range; see
:mod:`dyngrasp.shape_families`). Pure numpy/trimesh: no pybullet.
"""

from __future__ import annotations

import functools
import re
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from . import shape_families

__all__ = ["CatalogueObject", "catalogue", "object_names", "get_object", "SPLITS", "pybullet_data_path",
           "family_of", "FAMILIES", "NOVEL_FAMILIES", "folder_signature"]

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
    metres (box: full sizes x, y, z; cylinder/capsule: radius, length; sphere: radius),
    or ``compound``: the convex ``parts``, each ``(kind, dims, position, quaternion)`` with a
    ``box`` or ``cylinder`` kind and dims as above, posed in the body frame (m; quaternion
    x, y, z, w), simulated one collision shape per part; its mesh is their boolean union.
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
    parts: tuple[tuple[str, tuple[float, ...], tuple[float, float, float], tuple[float, float, float, float]], ...] = ()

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
    if obj.kind == "compound":
        return shape_families.union_mesh(obj.parts)  # closed and watertight: labels keep the cavities
    return _primitive_mesh(obj.kind, obj.dims)


def _load_obj(path: str) -> trimesh.Trimesh:
    """The triangle mesh in the file ``path`` (its own units and frame). A missing file raises
    ``FileNotFoundError``; a file that is not a usable mesh raises ``ValueError`` naming ``path`` and what is
    wrong: cannot parse (trimesh's error), faces index missing vertices, no triangles, non-finite vertices."""
    import errno

    if not Path(path).is_file():
        raise FileNotFoundError(errno.ENOENT, "mesh file not found", str(path))
    try:
        m = trimesh.load(path, force="mesh", process=False)
    except IndexError as e:  # trimesh's OBJ reader indexes the vertex array with the face indices
        raise ValueError(f"{path}: faces index missing vertices ({e})") from e
    except Exception as e:  # trimesh raises many types (ValueError, KeyError, UnicodeDecodeError, ...)
        raise ValueError(f"{path}: cannot parse: {type(e).__name__}: {e}") from e
    if not isinstance(m, trimesh.Trimesh) or len(m.faces) == 0:
        raise ValueError(f"{path}: no triangles in this mesh file")
    faces = np.asarray(m.faces)
    if faces.min() < 0 or faces.max() >= len(m.vertices):
        raise ValueError(f"{path}: faces index missing vertices (indices {int(faces.min())}..{int(faces.max())}, "
                         f"{len(m.vertices)} vertices)")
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
    return out + [_family_object(f) for f in shape_families.family_objects()]


def _family_object(f: shape_families.FamilyObject) -> CatalogueObject:
    """A shape-family object as a ``compound`` catalogue object: its own size (no rescaling) and its
    material volume (m^3) times the family density (kg/m^3), clipped to ``MASS_RANGE`` (kg)."""
    mesh = shape_families.union_mesh(f.parts)
    mass = float(np.clip(shape_families.material_volume(f.parts) * f.density, *MASS_RANGE))
    return CatalogueObject(name=f.name, split="novel", kind="compound", parts=f.parts, mass=mass, rgba=f.rgba,
                           extents=tuple(float(e) for e in mesh.extents))


#: object families: the random_urdfs of ``seen``/``similar``, then those of ``novel`` (AP can be reported by family)
NOVEL_FAMILIES = ("everyday", "primitive", *shape_families.FAMILIES)
FAMILIES = ("random_urdf", *NOVEL_FAMILIES)
_FAMILY_NAME = re.compile(r"(" + "|".join(shape_families.FAMILIES) + r")_\d{2}")


def family_of(name: str) -> str:
    """The family (one of ``FAMILIES``, or ``user`` for a folder's objects) of a catalogue object by name:
    ``random_042`` -> ``random_urdf``, ``duck`` -> ``everyday``, ``proc_box_00`` -> ``primitive``,
    ``mug_00`` -> ``mug``. Cheap (no mesh is loaded); an unknown name raises ``KeyError``."""
    if re.fullmatch(r"random_\d{3}", name):
        return "random_urdf"
    if re.fullmatch(r"proc_(box|cylinder|capsule|sphere)_\d{2}", name):
        return "primitive"
    if name in {n for _, n in _EVERYDAY}:
        return "everyday"
    m = _FAMILY_NAME.fullmatch(name)
    if m:
        return m.group(1)
    if name.startswith("user_"):
        return "user"
    raise KeyError(f"no catalogue object family for {name!r}")


def _user_folder(path: Path) -> list[CatalogueObject]:
    """The objects of the ``.urdf`` / ``.obj`` files under ``path`` (sizes as written, metres). A missing folder
    raises ``FileNotFoundError``; a broken file (unparsable, no triangles, faces indexing missing vertices, a URDF
    whose mesh file is missing) raises ``ValueError`` whose message starts with that file's path."""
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
        if f.suffix != ".urdf" and f.parent in urdf_stems:
            continue
        try:
            if f.suffix == ".urdf":
                m = _urdf_mesh(f)
                out.append(
                    CatalogueObject(
                        name=name, split="user", kind="urdf", path=str(f), mass=_mass_from(m),
                        rgba=_rgba_from_urdf(f), extents=tuple(float(e) for e in m.extents),
                    )
                )
            else:
                raw = _load_obj(str(f))
                lo, hi = raw.bounds
                obj = CatalogueObject(
                    name=name, split="user", kind="mesh", path=str(f), scale=1.0,
                    offset=tuple(float(c) for c in (lo + hi) / 2), rgba=_palette(_unit_hash(name)),
                )
                m = obj.mesh()
                ext = tuple(float(e) for e in m.extents)
                out.append(CatalogueObject(**{**obj.__dict__, "mass": _mass_from(m), "extents": ext}))
        except FileNotFoundError as e:  # only a URDF's mesh can be missing: f itself was found by rglob
            raise ValueError(f"{f}: mesh file referenced by {f.name} not found: {e.filename}") from e
        except (ValueError, OSError) as e:  # a broken mesh (its message names it), bad numbers, unreadable
            msg = str(e).strip("'\"")
            raise ValueError(msg if msg.startswith(str(f)) else f"{f}: {msg}") from e
        except RuntimeError as e:  # scipy's QhullError: the mass needs a convex hull with volume
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise ValueError(f"{f}: flat or degenerate mesh, no convex hull with volume ({first})") from e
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
    if name in _USER_OBJECTS:
        return _USER_OBJECTS[name]
    hint = " (objects of a folder are known by name once catalogue(folder) has loaded it)" if name.startswith(
        "user_") else ""
    raise KeyError(f"no catalogue object named {name!r}{hint}")


def catalogue(source: str = "seen") -> list[CatalogueObject]:
    """Objects of a split (``seen``, ``similar``, ``novel``, ``all``) or of a user folder path."""
    if source in SPLITS:
        return [get_object(n) for n in object_names(source)]
    looks_like_path = "/" in source or "\\" in source or source.startswith(".") or Path(source).exists()
    if not looks_like_path:
        raise ValueError(f"objects={source!r}: expected one of {', '.join(SPLITS)} or a folder path")
    path = Path(source).expanduser()
    objs = list(_user_folder_cached(str(path.resolve()), folder_signature(path)))
    _register_user_objects(objs)
    return objs


def folder_signature(path: str | Path) -> tuple[tuple[str, int, int], ...]:
    """(path inside the folder, size in bytes, mtime in ns) of every file under ``path``, hidden ones skipped: what a
    load of the folder is cached under, so an edited file is read again. ``()`` for a path that is not a folder."""
    root = Path(path).expanduser()
    if not root.is_dir():
        return ()
    out = []
    for f in sorted(p for p in root.rglob("*") if p.is_file()):
        rel = f.relative_to(root)
        if not any(part.startswith(".") for part in rel.parts):
            st = f.stat()
            out.append((rel.as_posix(), st.st_size, st.st_mtime_ns))
    return tuple(out)


@functools.lru_cache(maxsize=8)
def _user_folder_cached(path: str, signature: tuple) -> tuple[CatalogueObject, ...]:
    """:func:`_user_folder`, loaded once per folder and content (``signature``: :func:`folder_signature`); an
    evaluation job asks for its folder once per scene."""
    del signature  # the cache key only
    return tuple(_user_folder(Path(path)))


#: the objects of the user folders loaded in this process, by name: :func:`get_object` finds them there
_USER_OBJECTS: dict[str, CatalogueObject] = {}


def _register_user_objects(objs: list[CatalogueObject]) -> None:
    """Make a folder's objects known to :func:`get_object` by name. The folder loaded last holds a name: another
    folder's object of the same name (``user_mug`` from two folders) is replaced, and :func:`get_object`'s cache
    cleared, so a lookup never returns the other folder's geometry (the caches downstream are keyed by the object,
    not by its name)."""
    replaced = [o for o in objs if _USER_OBJECTS.get(o.name, o) != o]
    _USER_OBJECTS.update({o.name: o for o in objs})
    if replaced:
        get_object.cache_clear()
