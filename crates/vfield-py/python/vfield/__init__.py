"""3D-VField field banks on numpy arrays.

    import vfield
    bank = vfield.FieldBank.load("bank.safetensors")
    points, fields = bank.deform(points, gt_boxes, seed=0)          # OpenPCDet boxes (gravity centre)
    points, fields = bank.deform(points, boxes, box_format="mmdet3d")  # mmdet3d 1.x LiDAR boxes (bottom centre)

`points` is a float32 `[N, 3 + C]` array in the LiDAR frame (x forward, y left, z up), `boxes` a `[M, 7]` array
`[x, y, z, l, w, h, heading]`; only x, y, z of points inside a deformed box change, along their view ray from
`origin`. `fields[i]` is the `(group, variant)` box i got, `(-1, -1)` for boxes left alone.

Around the bank: `vfield.kitti_boxes(label, calib)` gives a KITTI label file's LiDAR boxes (OpenPCDet's
`gt_boxes_lidar`), `vfield.points_in_boxes(points, boxes)` the indices of the points inside each box.

The plug-ins: `vfield.openpcdet` (a `DataAugmentor` entry, `NAME: vfield`) and `vfield.mmdet3d` (the transform
`VField`). The bank file itself is safetensors: `safetensors.numpy.load_file(path)["fields"]` is the float32
`[G, N, R, 3]` array of root vectors, `["roots"]` the `[R, 3]` lattice roots in the same order.
"""

from ._vfield import FORMAT_VERSION, FieldBank, VfieldError, __version__, kitti_boxes, points_in_boxes

BOX_FORMATS = ("openpcdet", "mmdet3d")

__all__ = ["BOX_FORMATS", "FORMAT_VERSION", "FieldBank", "VfieldError", "__version__", "kitti_boxes", "load",
           "points_in_boxes"]

_CACHE: "dict[str, FieldBank]" = {}


def load(path) -> FieldBank:
    """The bank at `path`, loaded once per process (what the plug-ins use, so each DataLoader worker reads the
    file once, including workers started in spawn mode)."""
    import os

    key = os.path.realpath(os.fspath(path))
    bank = _CACHE.get(key)
    if bank is None:
        bank = FieldBank.load(key)
        _CACHE[key] = bank
    return bank


def _seed_from_numpy() -> int:
    """A seed from numpy's global generator, which OpenPCDet and mmdet3d seed per DataLoader worker."""
    import numpy as np

    return int(np.random.randint(0, 2**63 - 1, dtype=np.int64))
