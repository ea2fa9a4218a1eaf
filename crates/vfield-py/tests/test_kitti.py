"""`vfield.kitti_boxes` and `vfield.points_in_boxes`: a label whose LiDAR boxes are known by hand, the two box
formats, bad files, and the in-box test against its definition in numpy."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

import vfield

from conftest import ROOT, points_in_box

# LiDAR x forward, y left, z up -> camera x right, y down, z forward; R0_rect the identity.
CALIB = """P0: 700 0 600 0 0 700 180 0 0 0 1 0
P1: 700 0 600 0 0 700 180 0 0 0 1 0
P2: 700 0 600 0 0 700 180 0 0 0 1 0
P3: 700 0 600 0 0 700 180 0 0 0 1 0
R0_rect: 1 0 0 0 1 0 0 0 1
Tr_velo_to_cam: 0 -1 0 0 0 0 -1 0 1 0 0 0
Tr_imu_to_velo: 1 0 0 0 0 1 0 0 0 0 1 0
"""
# type trunc occl alpha bbox(4) h w l x y z rotation_y
LABEL = """Car 0.00 0 0.0 100 150 200 250 1.5 1.6 4.0 1.0 1.7 10.0 0.0
Pedestrian 0.00 0 0.0 300 150 320 250 1.8 0.6 0.8 -2.0 1.7 8.0 0.5
Car 0.10 1 0.0 400 150 500 250 1.4 1.7 3.9 -3.0 1.6 20.0 1.5707963267948966
DontCare -1 -1 -10 0 0 10 10 -1 -1 -1 -1000 -1000 -1000 -10
"""


@pytest.fixture
def frame(tmp_path):
    (tmp_path / "calib.txt").write_text(CALIB)
    (tmp_path / "label.txt").write_text(LABEL)
    return tmp_path / "label.txt", tmp_path / "calib.txt"


def test_kitti_boxes_in_the_lidar_frame(frame):
    label, calib = frame
    boxes = vfield.kitti_boxes(label, calib)
    assert boxes.shape == (2, 7) and boxes.dtype == np.float64
    # Camera bottom centre (1, 1.7, 10) is LiDAR (10, -1, -1.7), raised by h / 2; heading -(ry + pi / 2).
    np.testing.assert_allclose(boxes[0], [10.0, -1.0, -1.7 + 0.75, 4.0, 1.6, 1.5, -np.pi / 2], atol=1e-12)
    np.testing.assert_allclose(boxes[1, :6], [20.0, 3.0, -1.6 + 0.7, 3.9, 1.7, 1.4], atol=1e-12)
    assert abs(wrapped(boxes[1, 6] - np.pi)) < 1e-12
    # mmdet3d 1.x: z is the bottom centre.
    mm = vfield.kitti_boxes(label, calib, box_format="mmdet3d")
    np.testing.assert_allclose(mm[:, 2], [-1.7, -1.6], atol=1e-12)
    np.testing.assert_allclose(np.delete(mm, 2, axis=1), np.delete(boxes, 2, axis=1))
    both = vfield.kitti_boxes(label, calib, classes=["Car", "Pedestrian"])
    assert len(both) == 3 and both[1][3] == pytest.approx(0.8)
    assert vfield.kitti_boxes(label, calib, classes=["Cyclist"]).shape == (0, 7)


def test_kitti_boxes_name_the_bad_file(frame, tmp_path):
    label, calib = frame
    with pytest.raises(FileNotFoundError, match="nope.txt"):
        vfield.kitti_boxes(tmp_path / "nope.txt", calib)
    bad = tmp_path / "bad.txt"
    bad.write_text(LABEL.replace("1.6 4.0 1.0", "1.6 x 1.0"))
    with pytest.raises(vfield.VfieldError, match=r"bad\.txt:1"):
        vfield.kitti_boxes(bad, calib)
    with pytest.raises(vfield.VfieldError, match="box_format"):
        vfield.kitti_boxes(label, calib, box_format="kitti")


def wrapped(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def in_box_numpy(points, box, margin=0.0):
    c, s = np.cos(box[6]), np.sin(box[6])
    d = points[:, :3].astype(np.float64) - box[:3]
    local = np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]])
    return np.all(np.abs(local) <= box[3:6] / 2 + margin, axis=1)


def test_points_in_boxes_is_the_in_box_test():
    rng = np.random.default_rng(3)
    boxes = np.array([[10.0, 2.0, -0.8, 4.0, 1.8, 1.5, 0.7], [15.0, -3.0, -0.9, 3.8, 1.7, 1.4, -2.0]])
    inside = np.concatenate([points_in_box(b, 200, rng) for b in boxes])
    scatter = np.column_stack([rng.uniform(5, 20, (2000, 2)) - [0, 10], rng.uniform(-2, 1, 2000),
                               np.zeros(2000)]).astype(np.float32)
    points = np.concatenate([inside, scatter])
    for margin in (0.0, 0.3, -0.2):
        got = vfield.points_in_boxes(points, boxes, margin=margin)
        assert len(got) == 2
        for b, idx in zip(boxes, got):
            assert idx.dtype == np.int64
            np.testing.assert_array_equal(idx, np.flatnonzero(in_box_numpy(points, b, margin)))
    assert len(vfield.points_in_boxes(points, boxes)[0]) >= 200
    # The same boxes in mmdet3d's convention hold the same points.
    mm = boxes.copy()
    mm[:, 2] -= mm[:, 5] / 2
    for a, b in zip(vfield.points_in_boxes(points, boxes), vfield.points_in_boxes(points, mm, box_format="mmdet3d")):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(TypeError, match="float32"):
        vfield.points_in_boxes(points.astype(np.float64), boxes)


def sample_data():
    env = os.environ.get("VFIELD_SAMPLE_DATA")
    return (Path(env) if env else ROOT.parent / "shared" / "data") / "kitti-sample"


def test_real_kitti_boxes_are_openpcdets_gt_boxes_lidar():
    """OpenPCDet's `kitti_infos_*.pkl` hold every labelled object's `gt_boxes_lidar`, computed by its own calib
    code: the binding gives the same boxes, and the points inside them by its definition."""
    import pickle

    root = sample_data()
    if not (root / "kitti_infos_train.pkl").is_file():
        pytest.skip(f"no KITTI sample data at {root} (set VFIELD_SAMPLE_DATA)")
    infos = []
    for split in ("train", "val"):
        with open(root / f"kitti_infos_{split}.pkl", "rb") as f:
            infos += pickle.load(f)
    boxes_seen = 0
    for info in infos:
        fid = info["point_cloud"]["lidar_idx"]
        names = [n for n in info["annos"]["name"] if n != "DontCare"]
        label, calib = root / "training" / "label_2" / f"{fid}.txt", root / "training" / "calib" / f"{fid}.txt"
        boxes = vfield.kitti_boxes(label, calib, classes=sorted(set(names)))
        theirs = info["annos"]["gt_boxes_lidar"]
        np.testing.assert_allclose(boxes[:, :6], theirs[:, :6], atol=1e-6, err_msg=fid)
        # OpenPCDet leaves -(rotation_y + pi / 2) unwrapped; vfield wraps it into (-pi, pi].
        np.testing.assert_allclose(wrapped(boxes[:, 6] - theirs[:, 6]), 0.0, atol=1e-9, err_msg=fid)
        assert np.all(np.abs(boxes[:, 6]) <= np.pi)
        points = np.fromfile(root / "training" / "velodyne" / f"{fid}.bin", np.float32).reshape(-1, 4)
        for b, idx in zip(boxes, vfield.points_in_boxes(points, boxes)):
            np.testing.assert_array_equal(idx, np.flatnonzero(in_box_numpy(points, b)))
        boxes_seen += len(boxes)
    assert boxes_seen > 0
