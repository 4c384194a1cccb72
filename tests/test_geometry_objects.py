"""Camera geometry, frames and the object catalogue."""

import numpy as np
import pytest

from dyngrasp.geometry import RGBDFrame, invert_transform, look_at
from dyngrasp.objects import MAX_LONG, MAX_MID, SIZE_RANGE, catalogue, get_object, object_names


def test_look_at_is_opencv():
    T = look_at([1.0, 0.0, 1.0], [0.0, 0.0, 0.0])
    assert np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3))
    assert np.allclose(T[:3, 2], np.array([-1, 0, -1]) / np.sqrt(2))  # z forward
    assert T[2, 1] < 0  # image y points down in the world
    assert np.allclose(invert_transform(T) @ T, np.eye(4))


def test_frame_validation():
    K = np.eye(3)
    with pytest.raises(ValueError, match="NaN"):
        RGBDFrame(np.zeros((2, 2, 3), np.uint8), np.full((2, 2), np.nan), K, np.eye(4))
    with pytest.raises(ValueError, match="uint8"):
        RGBDFrame(np.zeros((2, 2, 3)), np.zeros((2, 2)), K, np.eye(4))
    f = RGBDFrame(np.zeros((2, 2, 3), np.uint8), np.zeros((2, 2)), K, np.eye(4))
    assert f.points_world().shape == (0, 3)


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
