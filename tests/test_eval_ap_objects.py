"""AP on a user's objects (``eval-ap --objects``) and the per-object AP."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from test_ap import BOX, GOOD, _grasps, _scene

from dyngrasp.app.cli import main
from dyngrasp.evaluation.ap import MIN_VISIBLE_PIXELS, TOP_K_PER_OBJECT, eval_image, visible_objects
from dyngrasp.evaluation.runner import per_object_ap


def test_per_object_precision_of_one_box():
    """The box's own top 10: its good grasp at rank 1 gives P@1 = 1 and P@k = 1/k beyond (missing grasps fail)."""
    acc, det = eval_image(_grasps(GOOD, 0.06), _scene(), 0, return_details=True)
    per = det["per_object"]
    assert set(per) == {0} and per[0].shape == (TOP_K_PER_OBJECT, 6)
    ok = det["mu"][0] > 0
    assert ok
    k = np.arange(1, TOP_K_PER_OBJECT + 1)
    good_cols = [j for j, m in enumerate((0.2, 0.4, 0.6, 0.8, 1.0, 1.2)) if det["mu"][0] <= m + 1e-9]
    np.testing.assert_allclose(per[0][:, good_cols], np.repeat((1.0 / k)[:, None], len(good_cols), axis=1))
    # no grasps at all: the object appears, and scores zero
    from dyngrasp.grasps import GraspSet

    _, det0 = eval_image(GraspSet.empty("camera"), _scene(), 0, return_details=True)
    assert set(det0["per_object"]) == {0} and not det0["per_object"][0].any()


def test_visible_objects_count_segmentation_pixels():
    scene = _scene()
    assert visible_objects(scene, 0) == [0]  # no seg: every object
    seg = np.full((1, 20, 20), -1, dtype=np.int16)
    scene = {**scene, "T_world_obj": np.repeat(scene["T_world_obj"], 3, axis=0), "seg": seg}
    seg[0, :10, :10] = 0  # 100 px
    seg[0, 10:, :2] = 2  # 20 px: under the threshold
    assert MIN_VISIBLE_PIXELS > 20
    assert visible_objects(scene, 0) == [0]


def test_per_object_ap_rows_sorted_worst_first_with_families():
    full, half = np.ones((TOP_K_PER_OBJECT, 6)), np.full((TOP_K_PER_OBJECT, 6), 0.5)
    recs = [{"objects": [{"name": "a", "acc": full}, {"name": "b", "acc": half}]},
            {"objects": [{"name": "a", "acc": half}, {"name": "c", "acc": full}]}]
    rows, fams = per_object_ap(recs)
    assert fams is None
    assert [(r["name"], r["images"], round(r["AP"], 6)) for r in rows] == [("b", 1, 50.0), ("a", 2, 75.0),
                                                                          ("c", 1, 100.0)]
    rows, fams = per_object_ap(recs, family=lambda n: "x" if n in "ab" else "y")
    assert [r["family"] for r in rows] == ["x", "x", "y"]
    assert fams == [{"family": "x", "objects": 2, "images": 3, "AP": pytest.approx(200 / 3), "AP0.8":
                     pytest.approx(200 / 3), "AP0.4": pytest.approx(200 / 3)},
                    {"family": "y", "objects": 1, "images": 1, "AP": 100.0, "AP0.8": 100.0, "AP0.4": 100.0}]


def _procedural_folder(root, n: int = 10):
    """``n`` procedural objects (boxes, cylinders, a two-box L as a URDF) written as files, seeded."""
    rng = np.random.default_rng(7)
    root.mkdir()
    for i in range(n - 1):
        if i % 2:
            m = trimesh.creation.cylinder(radius=float(rng.uniform(0.015, 0.03)), height=float(rng.uniform(0.04, 0.09)))
        else:
            m = trimesh.creation.box(extents=rng.uniform(0.025, 0.07, 3))
        m.export(root / f"shape_{i}.obj")
    (root / "ell").mkdir()
    trimesh.creation.box(extents=BOX).export(root / "ell" / "part.obj")
    (root / "ell" / "ell.urdf").write_text(
        '<robot name="ell"><link name="base"><inertial><mass value="0.1"/><inertia ixx="1e-4" ixy="0" ixz="0" '
        'iyy="1e-4" iyz="0" izz="1e-4"/></inertial><visual><geometry><mesh filename="part.obj"/></geometry>'
        '</visual><collision><geometry><mesh filename="part.obj"/></geometry></collision></link></robot>')
    return root


def test_eval_ap_on_a_folder_of_objects(tmp_path, monkeypatch, capsys):
    """10 procedural objects, 2 scenes of one view: the AP, the per-object table, the JSON, the cache key."""
    monkeypatch.setenv("DYNGRASP_CACHE", str(tmp_path / "cache"))
    folder = _procedural_folder(tmp_path / "objs")
    out = tmp_path / "ap.json"
    args = ["eval-ap", "--detector", "heuristic", "--objects", str(folder), "--scenes", "2", "--views", "1",
            "--no-progress", "--per-object"]
    assert main([*args, "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "user" in text and "per object, worst first" in text
    res = json.loads(out.read_text())
    assert res["split"] == "user" and res["scenes"] == 2 and res["images"] == 2
    assert res["objects"]["folder"] == str(folder.resolve()) and len(res["objects"]["hash"]) == 12
    names = [r["name"] for r in res["per_object"]]
    assert names and all(n.startswith("user_") for n in names)
    aps = [r["AP"] for r in res["per_object"]]
    assert aps == sorted(aps) and all(0.0 <= a <= 100.0 for a in aps)
    assert "per_family" not in res  # a user folder has no families
    cached = sorted((tmp_path / "cache" / "testsets").rglob("*.npz"))
    assert len(cached) == 2 and all(f"user-{res['objects']['hash']}" in str(p) for p in cached)
    # the same run again reads the cache and gives the same numbers; another protocol works on it
    assert main([*args, "--out", str(out), "--protocol", "graspnet"]) == 0
    assert json.loads(out.read_text())["protocol"] == "graspnet"
    assert main([*args, "--out", str(out)]) == 0
    assert json.loads(out.read_text())["AP"] == res["AP"]
    assert len(sorted((tmp_path / "cache" / "testsets").rglob("*.npz"))) == 2
    # editing a mesh changes the folder's hash: fresh scenes
    trimesh.creation.box(extents=(0.03, 0.03, 0.03)).export(folder / "shape_0.obj")
    assert main([*args, "--out", str(out)]) == 0
    assert json.loads(out.read_text())["objects"]["hash"] != res["objects"]["hash"]
    capsys.readouterr()


def test_eval_ap_objects_errors(tmp_path, capsys):
    folder = _procedural_folder(tmp_path / "objs", n=3)
    assert main(["eval-ap", "--detector", "heuristic", "--objects", str(folder), "--split", "seen"]) == 2
    assert "not both" in capsys.readouterr().err
    assert main(["eval-ap", "--detector", "heuristic", "--objects", str(tmp_path / "missing")]) == 2
    assert "missing" in capsys.readouterr().err
    (folder / "broken.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 99\n")
    assert main(["eval-ap", "--detector", "heuristic", "--objects", str(folder)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "broken.obj" in err[0] and "Traceback" not in err[0]


@pytest.mark.slow
def test_oracle_on_a_folder_builds_its_labels(tmp_path, monkeypatch, capsys):
    """The oracle poses the folder's labels: built on demand (cached), then a near-perfect AP."""
    monkeypatch.setenv("DYNGRASP_CACHE", str(tmp_path / "cache"))
    folder = _procedural_folder(tmp_path / "objs", n=4)
    out = tmp_path / "ap.json"
    assert main(["eval-ap", "--detector", "oracle", "--objects", str(folder), "--scenes", "1", "--views", "1",
                 "--no-progress", "--out", str(out)]) == 0
    assert json.loads(out.read_text())["AP"] > 70.0
    capsys.readouterr()


def test_two_folders_with_one_name_never_share_geometry(tmp_path):
    """``user_block`` from two folders: the folder loaded last holds the name, and the judge's model points follow
    it (no stale cache keyed by the name)."""
    from dyngrasp.evaluation.scene_models import model_points
    from dyngrasp.objects import catalogue, get_object

    for name, size in (("a", 0.03), ("b", 0.06)):
        (tmp_path / name).mkdir()
        trimesh.creation.box(extents=(size, size, size)).export(tmp_path / name / "block.obj")
    catalogue(str(tmp_path / "a"))
    small = np.ptp(model_points("user_block"), axis=0).max()
    catalogue(str(tmp_path / "b"))
    assert get_object("user_block").path == str(tmp_path / "b" / "block.obj")
    big = np.ptp(model_points("user_block"), axis=0).max()
    assert big > 1.5 * small
