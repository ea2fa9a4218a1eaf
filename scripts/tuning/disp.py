"""Mean displacement |m| that each bank of study.sh applies to points spread in a car's box (every group, every
seed), with the vfield Python package. Usage: python disp.py OUT  (study.sh's folder)."""
import glob
import sys

import numpy as np
import vfield

rng = np.random.default_rng(0)
box = np.array([15.0, 2.0, -0.9, 4.6, 1.8, 1.6, 0.4])  # OpenPCDet order: x, y, z, dx, dy, dz, heading
n = 4000
loc = rng.uniform(-0.5, 0.5, (n, 3)) * box[3:6]
c, s = np.cos(box[6]), np.sin(box[6])
pts = np.zeros((n, 4), np.float32)
pts[:, 0] = box[0] + c * loc[:, 0] - s * loc[:, 1]
pts[:, 1] = box[1] + s * loc[:, 0] + c * loc[:, 1]
pts[:, 2] = box[2] + loc[:, 2]
for kind in ["nearest_k1", "inverse-distance_k2", "sum_k2"]:
    ms = []
    for f in sorted(glob.glob(f"{sys.argv[1]}/{kind}_s?.safetensors")):
        b = vfield.FieldBank.load(f)
        for g in range(b.groups):
            out = b.deform_object(pts, box, g, 0)
            ms.append(np.linalg.norm(out[:, :3] - pts[:, :3], axis=1).mean())
    print(f"{kind}: mean |m| {100 * np.mean(ms):.1f} cm ({len(ms)} group x seed pairs)")
