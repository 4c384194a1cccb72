"""Procedural shape families of the ``novel`` split: concave and thin household-like objects.

Families (``FAMILIES``; ``OBJECTS_PER_FAMILY`` objects each, named ``<family>_<NN>``, e.g. ``mug_00``):

* ``mug``      -- a wall of 12 boxes around a circle, a bottom disc and a C handle of three boxes
* ``bowl``     -- a base disc and a wall of 15 boxes tilted outwards
* ``plate``    -- a thin base disc and a nearly flat rim of 15 tilted boxes (stays thin: < 2.5 cm)
* ``thin_box`` -- one thin box lying flat (a book, a phone, a tray)
* ``tool``     -- a cylindrical handle with a head: a hammer head (even index) or a spatula blade (odd)
* ``l_shape`` / ``t_shape`` -- two bars of square-ish section joined in an L or a T
* ``ring``     -- a torus approximated by 16 boxes around a circle, lying flat

Every object is a set of CONVEX parts (PyBullet collides each part as it is, so a mug keeps its
cavity), each ``(kind, dims, position, quaternion)`` in the body frame: kind ``box`` (dims: full
sizes x, y, z, m) or ``cylinder`` (dims: radius, length along the part's z, m); position (m) and
quaternion (x, y, z, w) of the part frame in the body frame. The body frame has z up in the object's
natural resting pose and its origin at the centre of the bounding box of all parts (as every
catalogue object); at most ``MAX_PARTS`` (16) parts, what PyBullet keeps of a compound shape.
:func:`union_mesh` is the closed (watertight) boolean union of the parts, the mesh
that grasp labels and the AP judge use.

Sizes come from each family's ranges (``SIZE_RULES``, metres, the family's own: no rescaling), chosen
so a Franka Panda parallel gripper (0.08 m opening, ~2 cm wide fingers reaching ~4.5 cm) finds a rim,
wall, handle or edge to close on, walls are at least 4 mm thick and footprints fit a 50 x 50 cm
workspace. Masses are the union's material volume times the family's density (``DENSITY``, kg/m^3)
clipped to ``MASS_RANGE`` (kg). Each object is generated from a fixed seed (``_SEEDS`` and its
index): the set is part of the benchmark definition. Pure numpy/trimesh (boolean engine manifold3d);
no pybullet.
"""

from __future__ import annotations

import colorsys
import functools
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

__all__ = ["FAMILIES", "OBJECTS_PER_FAMILY", "MAX_PARTS", "SIZE_RULES", "DENSITY", "MASS_RANGE", "Part", "FamilyObject",
           "family_object", "family_objects", "part_mesh", "union_mesh", "material_volume"]

#: a convex part: (kind, dims, position xyz in m, quaternion xyzw), body frame
Part = tuple[str, tuple[float, ...], tuple[float, float, float], tuple[float, float, float, float]]

FAMILIES = ("mug", "bowl", "plate", "thin_box", "tool", "l_shape", "t_shape", "ring")
OBJECTS_PER_FAMILY = 6
MASS_RANGE = (0.03, 0.4)  # kg: what a Panda lifts with a 40 N grip
#: material density per family (kg/m^3): ceramic mugs, bowls and plates; card/wood boxes; a wood/steel
#: tool average; wooden L and T pieces; plastic rings
DENSITY = {"mug": 2000.0, "bowl": 2000.0, "plate": 1800.0, "thin_box": 600.0, "tool": 1500.0,
           "l_shape": 700.0, "t_shape": 700.0, "ring": 1200.0}
#: sampling ranges (m; angles in degrees) of each family, uniform per object
SIZE_RULES: dict[str, dict[str, tuple[float, float]]] = {
    # outer radius, wall thickness, height, handle gap (wall to grip), handle height, handle bar width
    "mug": {"radius": (0.030, 0.038), "wall": (0.005, 0.007), "height": (0.075, 0.10),
            "handle_gap": (0.022, 0.030), "handle_height": (0.045, 0.060), "handle_width": (0.012, 0.016)},
    # base radius, wall tilt from vertical, wall slant length, wall thickness (top diameter <= 18 cm)
    "bowl": {"base_radius": (0.030, 0.040), "tilt_deg": (35.0, 50.0), "wall_length": (0.045, 0.060),
             "wall": (0.005, 0.007)},
    # base radius, rim tilt from vertical, rim slant length, thickness (diameter <= 18 cm, height < 2.5 cm)
    "plate": {"base_radius": (0.045, 0.055), "tilt_deg": (65.0, 75.0), "rim_length": (0.025, 0.035),
              "wall": (0.004, 0.005)},
    # long side, short side (fits between the fingers), thickness
    "thin_box": {"length": (0.09, 0.16), "width": (0.045, 0.07), "thickness": (0.008, 0.02)},
    # handle radius and length; hammer head (x, y, z) or spatula blade (length, width, thickness)
    "tool": {"handle_radius": (0.010, 0.014), "handle_length": (0.11, 0.15), "head_x": (0.022, 0.030),
             "head_y": (0.07, 0.09), "head_z": (0.022, 0.030), "blade_length": (0.06, 0.08),
             "blade_width": (0.05, 0.07), "blade_thickness": (0.005, 0.007)},
    # bar width and height (the grasped section), the two arm lengths
    "l_shape": {"bar_width": (0.02, 0.032), "bar_height": (0.02, 0.032), "arm_a": (0.08, 0.12),
                "arm_b": (0.06, 0.10)},
    "t_shape": {"bar_width": (0.02, 0.032), "bar_height": (0.02, 0.032), "arm_a": (0.08, 0.12),
                "arm_b": (0.06, 0.10)},
    # mean radius (hole >= 4 cm across), radial tube thickness, tube height
    "ring": {"radius": (0.032, 0.050), "tube": (0.010, 0.018), "height": (0.012, 0.020)},
}
_SEEDS = {"mug": 8101, "bowl": 8102, "plate": 8103, "thin_box": 8104, "tool": 8105, "l_shape": 8106,
          "t_shape": 8107, "ring": 8108}
_HUES = {"mug": 0.02, "bowl": 0.12, "plate": 0.55, "thin_box": 0.3, "tool": 0.08, "l_shape": 0.7,
         "t_shape": 0.8, "ring": 0.92}
_IDENTITY = (0.0, 0.0, 0.0, 1.0)
#: parts per object at most: PyBullet's compound shape arrays (createCollisionShapeArray) keep only the first 16
MAX_PARTS = 16
_CYL_SECTIONS = 24  # polygon sides of a cylinder part's mesh (a multiple of 4: its bounding box is exact)


@dataclass(frozen=True)
class FamilyObject:
    """One generated object: its parts (body frame, bounding-box centred), density (kg/m^3) and colour."""

    name: str
    family: str
    parts: tuple[Part, ...]
    density: float
    rgba: tuple[float, float, float, float]


def _f(x) -> float:
    return round(float(x), 9)  # stable, readable numbers (a part tuple is part of a cache key)


def _quat(rot: Rotation) -> tuple[float, float, float, float]:
    q = rot.as_quat()
    return (_f(q[0]), _f(q[1]), _f(q[2]), _f(q[3]))


def _box(size, pos, rot: Rotation | None = None) -> Part:
    return ("box", tuple(_f(s) for s in size), (_f(pos[0]), _f(pos[1]), _f(pos[2])),
            _IDENTITY if rot is None else _quat(rot))


def _cylinder(radius: float, length: float, pos, rot: Rotation | None = None) -> Part:
    return ("cylinder", (_f(radius), _f(length)), (_f(pos[0]), _f(pos[1]), _f(pos[2])),
            _IDENTITY if rot is None else _quat(rot))


def _ring_wall(r_out: float, thickness: float, height: float, z0: float, n: int) -> list[Part]:
    """``n`` boxes around the z axis: a vertical wall of outer radius ``r_out`` from ``z0`` to ``z0 + height``.
    Each box is a little wider than the outer polygon side so that neighbours overlap at the corners."""
    w = 2.0 * r_out * np.tan(np.pi / n) * 1.02
    r = r_out - thickness / 2
    out = []
    for k in range(n):
        th = 2.0 * np.pi * k / n
        out.append(_box((thickness, w, height), (r * np.cos(th), r * np.sin(th), z0 + height / 2),
                        Rotation.from_euler("z", th)))
    return out


def _cone_wall(r0: float, z0: float, tilt: float, length: float, thickness: float, n: int, rows: int) -> list[Part]:
    """A wall leaning outwards by ``tilt`` (rad from vertical): ``rows`` x ``n`` boxes whose mid-surface runs
    from radius ``r0`` at height ``z0`` for ``length`` (m) along the slant. Each box reaches ``thickness / 2``
    below its row so rows (and the first row and what it stands on) overlap."""
    s_dir = np.array([np.sin(tilt), np.cos(tilt)])  # (r, z) direction along the slant
    out = []
    seg = length / rows
    ext = thickness / 2
    for j in range(rows):
        s_lo, s_hi = j * seg - ext, (j + 1) * seg
        s_c = (s_lo + s_hi) / 2
        r_c, z_c = np.array([r0, z0]) + s_c * s_dir
        # as wide as the outer polygon side at the top: no slits at the rim; lower down the boxes overlap more
        # and their ends stand out of the wall a little (< 4 mm at the bottom, tapering to nothing at the top)
        r_outer = r0 + s_hi * np.sin(tilt) + thickness / 2 * np.cos(tilt)
        w = 2.0 * r_outer * np.tan(np.pi / n) * 1.02
        for k in range(n):
            th = 2.0 * np.pi * k / n
            rot = Rotation.from_euler("z", th) * Rotation.from_euler("y", tilt)
            out.append(_box((thickness, w, s_hi - s_lo), (r_c * np.cos(th), r_c * np.sin(th), z_c), rot))
    return out


def _uniform(rng: np.random.Generator, rule: tuple[float, float]) -> float:
    return float(rng.uniform(*rule))


def _mug(rng: np.random.Generator, index: int) -> list[Part]:
    r = SIZE_RULES["mug"]
    R, t, H = _uniform(rng, r["radius"]), _uniform(rng, r["wall"]), _uniform(rng, r["height"])
    gap, hw = _uniform(rng, r["handle_gap"]), _uniform(rng, r["handle_width"])
    hh = min(_uniform(rng, r["handle_height"]), H - 0.03)
    bar = 0.010  # handle bar section along the other axis (m)
    bottom = 0.006  # m
    parts = _ring_wall(R, t, H, 0.0, 12)  # box 0 is centred on +x, where the handle attaches
    parts.append(_cylinder(R - t / 2, bottom, (0.0, 0.0, bottom / 2)))
    z_top = H - 0.012 - bar / 2
    z_bot = z_top - hh
    x_in, x_out = R - t / 2, R + gap + bar  # arms start inside the wall (never in the cavity)
    for z in (z_top, z_bot):
        parts.append(_box((x_out - x_in, hw, bar), ((x_in + x_out) / 2, 0.0, z)))
    parts.append(_box((bar, hw, hh + bar), (R + gap + bar / 2, 0.0, (z_top + z_bot) / 2)))
    return parts


def _dish(rng: np.random.Generator, family: str, length_key: str, base: float) -> list[Part]:
    """A base disc ``base`` (m) thick and a wall of MAX_PARTS - 1 boxes leaning outwards: a bowl or a plate."""
    r = SIZE_RULES[family]
    rb, tilt = _uniform(rng, r["base_radius"]), np.deg2rad(_uniform(rng, r["tilt_deg"]))
    L, t = _uniform(rng, r[length_key]), _uniform(rng, r["wall"])
    return [_cylinder(rb, base, (0.0, 0.0, base / 2))] + _cone_wall(rb - t / 2, base, tilt, L, t, MAX_PARTS - 1, 1)


def _bowl(rng: np.random.Generator, index: int) -> list[Part]:
    return _dish(rng, "bowl", "wall_length", 0.006)


def _plate(rng: np.random.Generator, index: int) -> list[Part]:
    return _dish(rng, "plate", "rim_length", 0.005)


def _thin_box(rng: np.random.Generator, index: int) -> list[Part]:
    r = SIZE_RULES["thin_box"]
    return [_box((_uniform(rng, r["length"]), _uniform(rng, r["width"]), _uniform(rng, r["thickness"])),
                 (0.0, 0.0, 0.0))]


def _tool(rng: np.random.Generator, index: int) -> list[Part]:
    r = SIZE_RULES["tool"]
    rh, lh = _uniform(rng, r["handle_radius"]), _uniform(rng, r["handle_length"])
    along_x = Rotation.from_euler("y", np.pi / 2)
    parts = [_cylinder(rh, lh, (0.0, 0.0, 0.0), along_x)]
    if index % 2 == 0:  # hammer: a head across the handle's end, the handle half-way into it
        head = (_uniform(rng, r["head_x"]), _uniform(rng, r["head_y"]), _uniform(rng, r["head_z"]))
        parts.append(_box(head, (lh / 2, 0.0, 0.0)))
    else:  # spatula: a flat blade level with the bottom of the handle, overlapping its end by 1 cm
        bl, bw, bt = (_uniform(rng, r["blade_length"]), _uniform(rng, r["blade_width"]),
                      _uniform(rng, r["blade_thickness"]))
        parts.append(_box((bl, bw, bt), (lh / 2 + bl / 2 - 0.01, 0.0, -rh + bt / 2)))
    return parts


def _bars(rng: np.random.Generator, family: str) -> tuple[float, float, float, float]:
    r = SIZE_RULES[family]
    return (_uniform(rng, r["bar_width"]), _uniform(rng, r["bar_height"]), _uniform(rng, r["arm_a"]),
            _uniform(rng, r["arm_b"]))


def _l_shape(rng: np.random.Generator, index: int) -> list[Part]:
    b, h, a1, a2 = _bars(rng, "l_shape")
    return [_box((a1, b, h), (a1 / 2, b / 2, 0.0)), _box((b, a2, h), (b / 2, a2 / 2, 0.0))]


def _t_shape(rng: np.random.Generator, index: int) -> list[Part]:
    b, h, a1, a2 = _bars(rng, "t_shape")
    return [_box((a1, b, h), (0.0, 0.0, 0.0)), _box((b, a2, h), (0.0, -a2 / 2, 0.0))]


def _ring(rng: np.random.Generator, index: int) -> list[Part]:
    r = SIZE_RULES["ring"]
    rm, a, h = _uniform(rng, r["radius"]), _uniform(rng, r["tube"]), _uniform(rng, r["height"])
    return _ring_wall(rm + a / 2, a, h, 0.0, 16)


_BUILDERS = {"mug": _mug, "bowl": _bowl, "plate": _plate, "thin_box": _thin_box, "tool": _tool,
             "l_shape": _l_shape, "t_shape": _t_shape, "ring": _ring}


def part_mesh(part: Part) -> trimesh.Trimesh:
    """Closed mesh of one part in the body frame (m)."""
    kind, dims, pos, quat = part
    if kind == "box":
        m = trimesh.creation.box(extents=dims)
    elif kind == "cylinder":
        m = trimesh.creation.cylinder(radius=dims[0], height=dims[1], sections=_CYL_SECTIONS)
    else:
        raise ValueError(f"unknown part kind {kind!r} (expected box or cylinder)")
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(quat).as_matrix()
    T[:3, 3] = pos
    m.apply_transform(T)
    return m


def _canonical(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """The same surface with vertices in lexicographic order and faces sorted: byte-identical for the same
    geometry whatever order the boolean engine emitted it in (label caches key on the bytes)."""
    v = np.asarray(mesh.vertices, dtype=float)
    order = np.lexsort(v.T[::-1])
    inv = np.empty_like(order)
    inv[order] = np.arange(len(order))
    f = inv[np.asarray(mesh.faces)]
    f = np.take_along_axis(f, (np.arange(3) + np.argmin(f, axis=1)[:, None]) % 3, axis=1)  # keeps the winding
    f = f[np.lexsort(f.T[::-1])]
    return trimesh.Trimesh(vertices=v[order], faces=f, process=False)


def _manifold_union(meshes: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    """The boolean union of closed meshes by manifold3d (float32 vertices, as its Mesh holds them), merged pairwise
    in a cascade (trimesh's ``reduce_cascade``: the order trimesh's own manifold engine uses)."""
    import manifold3d
    from trimesh.iteration import reduce_cascade

    solids = [manifold3d.Manifold(mesh=manifold3d.Mesh(vert_properties=np.asarray(m.vertices, dtype=np.float32),
                                                       tri_verts=np.asarray(m.faces, dtype=np.uint32)))
              for m in meshes]
    out = reduce_cascade(lambda a, b: a + b, solids).to_mesh()
    return trimesh.Trimesh(vertices=out.vert_properties, faces=out.tri_verts, process=False)


@functools.lru_cache(maxsize=512)
def _union_cached(parts: tuple[Part, ...]) -> trimesh.Trimesh:
    meshes = [part_mesh(p) for p in parts]
    m = meshes[0] if len(meshes) == 1 else _manifold_union(meshes)
    m = _canonical(m)
    if not m.is_watertight or m.volume <= 0:
        raise ValueError(f"the union of {len(parts)} parts is not a closed, outward-facing surface")
    return m


def union_mesh(parts: tuple[Part, ...]) -> trimesh.Trimesh:
    """Closed, watertight boolean union of the parts (body frame, m): the object's surface for labels and
    the AP judge (overlaps merged, cavities kept)."""
    return _union_cached(tuple(parts)).copy()


def material_volume(parts: tuple[Part, ...]) -> float:
    """Volume (m^3) of the material: the union of the parts, not its convex hull."""
    return float(_union_cached(tuple(parts)).volume)


def _centred(parts: list[Part]) -> tuple[Part, ...]:
    """Parts moved so that the centre of their bounding box (= the union's) is the origin."""
    v = np.concatenate([part_mesh(p).vertices for p in parts])
    c = (v.min(axis=0) + v.max(axis=0)) / 2
    return tuple((k, d, (_f(p[0] - c[0]), _f(p[1] - c[1]), _f(p[2] - c[2])), q) for k, d, p, q in parts)


@functools.lru_cache(maxsize=128)
def family_object(family: str, index: int) -> FamilyObject:
    """Object ``index`` (0-based) of a family, generated from the family's fixed seed."""
    if family not in _BUILDERS:
        raise ValueError(f"unknown shape family {family!r}; expected one of {', '.join(FAMILIES)}")
    rng = np.random.default_rng([_SEEDS[family], int(index)])
    parts = _centred(_BUILDERS[family](rng, int(index)))
    if len(parts) > MAX_PARTS:
        raise ValueError(f"{family}_{int(index):02d} has {len(parts)} parts; PyBullet keeps {MAX_PARTS} per body")
    r, g, b = colorsys.hsv_to_rgb((_HUES[family] + 0.05 * float(rng.uniform(-1, 1))) % 1.0, 0.6, 0.85)
    return FamilyObject(name=f"{family}_{int(index):02d}", family=family, parts=parts, density=DENSITY[family],
                        rgba=(_f(r), _f(g), _f(b), 1.0))


def family_objects() -> list[FamilyObject]:
    """All generated objects: ``OBJECTS_PER_FAMILY`` per family, in ``FAMILIES`` order."""
    return [family_object(f, i) for f in FAMILIES for i in range(OBJECTS_PER_FAMILY)]
