"""Camera geometry, frames and the object catalogue."""

import re
import warnings

import numpy as np
import pytest

from dyngrasp.geometry import RGBDFrame, intrinsics_from_fov, invert_transform, look_at
from dyngrasp.objects import MAX_LONG, MAX_MID, SIZE_RANGE, catalogue, get_object, object_names


def test_look_at_is_opencv():
    T = look_at([1.0, 0.0, 1.0], [0.0, 0.0, 0.0])
    assert np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3))
    assert np.allclose(T[:3, 2], np.array([-1, 0, -1]) / np.sqrt(2))  # z forward
    assert T[2, 1] < 0  # image y points down in the world
    assert np.allclose(invert_transform(T) @ T, np.eye(4))


def test_frame_validation():
    K = np.eye(3)
    with pytest.raises(ValueError, match="negative"):
        RGBDFrame(np.zeros((2, 2, 3), np.uint8), np.full((2, 2), -0.5), K, np.eye(4))
    with pytest.raises(ValueError, match="uint8"):
        RGBDFrame(np.zeros((2, 2, 3)), np.zeros((2, 2)), K, np.eye(4))
    f = RGBDFrame(np.zeros((2, 2, 3), np.uint8), np.zeros((2, 2)), K, np.eye(4))
    assert f.points_world().shape == (0, 3)


def _top_view(w: int = 160, h: int = 120) -> RGBDFrame:
    """Top view 0.6 m above a plane with a 6 x 4 cm box 5 cm tall in the middle (OpenCV camera)."""
    K = intrinsics_from_fov(w, h, 50.0)
    depth = np.full((h, w), 0.6, np.float32)
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    x, y = (u - K[0, 2]) * 0.55 / K[0, 0], (v - K[1, 2]) * 0.55 / K[1, 1]
    depth[(np.abs(x) < 0.03) & (np.abs(y) < 0.02)] = 0.55
    return RGBDFrame(np.zeros((h, w, 3), np.uint8), depth, K, look_at([0.5, 0.0, 0.6], [0.5, 0.0, 0.0]))


def _holes(depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(mask of 3 NaN + 2 inf + 1 -inf pixels and a row of NaN across the box; the depth with them set)."""
    bad = depth.copy()
    bad[10, 10], bad[11, 12], bad[50, 3] = np.nan, np.nan, np.nan
    bad[70, 80], bad[5, 100] = np.inf, np.inf
    bad[100, 150] = -np.inf
    bad[60, 40:120] = np.nan
    return ~np.isfinite(bad), bad


def test_nan_and_inf_depth_are_no_reading_with_one_warning():
    clean = _top_view()
    hole, bad = _holes(clean.depth)
    given = bad.copy()
    n = int(hole.sum())
    with pytest.warns(RuntimeWarning, match=rf"^depth: {n} NaN/inf pixels of {bad.size} treated as no reading \(0\)$") \
            as rec:
        f = RGBDFrame(clean.rgb, bad, clean.K, clean.T_world_cam)
    assert len(rec) == 1 and rec[0].filename == __file__  # one line per frame, pointing at the caller
    assert f.depth.dtype == np.float32 and np.isfinite(f.depth).all()
    assert (f.depth[hole] == 0).all() and np.array_equal(f.depth[~hole], clean.depth[~hole])
    np.testing.assert_array_equal(bad, given)  # the caller's array is left as it was (NaN and inf included)
    b64 = bad.astype(np.float64)
    with pytest.warns(RuntimeWarning, match=f"depth: {n} NaN/inf"):
        f64 = RGBDFrame(clean.rgb, b64, clean.K, clean.T_world_cam)  # float64 in: float32 out, same rule
    assert f64.depth.dtype == np.float32 and np.array_equal(f64.depth, f.depth) and np.isnan(b64).sum() == n - 3
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a clean frame warns about nothing
        g = RGBDFrame(clean.rgb, clean.depth, clean.K, clean.T_world_cam)
    assert g.depth is clean.depth  # and is not copied
    with pytest.warns(RuntimeWarning, match="1 NaN/inf"), pytest.raises(ValueError, match="negative"):
        neg = bad.copy()
        neg[0, 0] = -0.1
        neg[~np.isfinite(neg)] = 0.6
        neg[1, 1] = np.nan
        RGBDFrame(clean.rgb, neg, clean.K, clean.T_world_cam)  # NaN is fine, a negative depth still is not


def test_detector_sees_nan_holes_as_zeros():
    from dyngrasp.detection.registry import make_detector

    clean = _top_view()
    hole, bad = _holes(clean.depth)
    zeros = np.where(hole, 0.0, bad).astype(np.float32)
    with pytest.warns(RuntimeWarning, match="NaN/inf pixels"):
        f_nan = RGBDFrame(clean.rgb, bad, clean.K, clean.T_world_cam)
    f_zero = RGBDFrame(clean.rgb, zeros, clean.K, clean.T_world_cam)
    a = make_detector("heuristic", seed=0).detect(f_nan)
    b = make_detector("heuristic", seed=0).detect(f_zero)
    assert len(a) > 0 and len(a) == len(b)
    for name in ("translations", "rotations", "widths", "depths", "scores"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_splits_are_disjoint_and_sized():
    seen, similar, novel = (set(object_names(s)) for s in ("seen", "similar", "novel"))
    assert len(seen) == 699 and len(similar) == 300 and len(novel) >= 30
    assert not (seen & similar) and not (seen & novel) and not (similar & novel)


@pytest.mark.parametrize("name", ["random_000", "random_699", "random_999", "duck", "proc_box_00"])
def test_objects_fit_the_gripper(name):
    o = get_object(name)
    ext = np.sort(o.extents)
    assert ext[0] <= SIZE_RANGE[1] + 1e-6 and ext[1] <= MAX_MID + 1e-6 and ext[2] <= MAX_LONG + 1e-6
    assert 0.03 <= o.mass <= 0.4
    m = o.mesh()
    assert np.allclose(m.bounds.mean(0), 0, atol=1e-6)  # body frame at the bounding-box centre


def test_bad_sources(tmp_path):
    with pytest.raises(ValueError, match="expected one of"):
        catalogue("nonsense")
    with pytest.raises(FileNotFoundError):
        catalogue(str(tmp_path / "missing"))
    with pytest.raises(ValueError, match="no .urdf or .obj"):
        catalogue(str(tmp_path))


_TETRA = "v 0 0 0\nv 0.05 0 0\nv 0 0.04 0\nv 0 0 0.03\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"
_URDF = ('<robot name="thing"><link name="base"><collision><geometry><mesh filename="{mesh}" scale="1 1 1"/>'
         '</geometry></collision></link></robot>\n')


@pytest.mark.parametrize("files, culprit, what", [
    ({"bad.obj": "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 99\n"}, "bad.obj", "faces index missing vertices"),
    ({"bad.obj": "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 -7\n"}, "bad.obj", "faces index missing vertices"),
    ({"bad.obj": "v 0 0 0\nv 1 0 x\nv 0 1 0\nf 1 2 3\n"}, "bad.obj", "cannot parse: "),
    ({"bad.obj": "this is not a mesh \x00\xff\n"}, "bad.obj", "no triangles"),
    ({"bad.obj": ""}, "bad.obj", "no triangles"),
    ({"bad.obj": "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"}, "bad.obj", "flat or degenerate mesh"),
    ({"bad.obj": "v 0 0 0\nv 1 0 0\nv nan 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\n"}, "bad.obj", "non-finite vertices"),
    ({"x/thing.urdf": _URDF.format(mesh="meshes/thing.obj")}, "x/thing.urdf",
     "mesh file referenced by thing.urdf not found: .*x/meshes/thing.obj"),
    ({"x/thing.urdf": _URDF.format(mesh="m.obj"), "x/m.obj": "v 0 0 0\nf 1 2 3\n"}, "x/thing.urdf",
     "m.obj: faces index missing vertices"),
])
def test_a_broken_file_in_an_object_folder_is_named(tmp_path, files, culprit, what):
    (tmp_path / "good.obj").write_text(_TETRA)  # a good file beside the broken one
    for rel, text in files.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_bytes(text.encode("latin-1"))
    with pytest.raises(ValueError, match=f"^{re.escape(str(tmp_path / culprit))}: .*{what}") as e:
        catalogue(str(tmp_path))
    if what.startswith(("faces", "cannot parse", "flat", "mesh file")):  # trimesh's or scipy's error, chained
        assert e.value.__cause__ is not None
    assert "\n" not in str(e.value)  # one line: the CLI prints it as is


def test_a_good_object_folder_loads(tmp_path):
    (tmp_path / "tetra.obj").write_text(_TETRA)
    (tmp_path / "u").mkdir()
    (tmp_path / "u" / "thing.urdf").write_text(_URDF.format(mesh="thing.obj"))
    (tmp_path / "u" / "thing.obj").write_text(_TETRA)  # belongs to the URDF: not an object of its own
    objs = {o.name: o for o in catalogue(str(tmp_path))}
    assert set(objs) == {"user_tetra", "user_u_thing"}
    assert objs["user_tetra"].kind == "mesh" and objs["user_u_thing"].kind == "urdf"
    assert np.allclose(sorted(objs["user_tetra"].extents), [0.03, 0.04, 0.05])
    assert len(objs["user_u_thing"].mesh().faces) == 4
