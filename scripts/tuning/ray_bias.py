"""Does a ray-constrained field make a car's nearest visible points nearer? For every Car of a KITTI-format split
with enough points, each bank deforms it (every variant of its group) and this prints how the car's near-surface
depth moves: the 5th percentile and the minimum of its points' ranges, and the mean signed slide of all its points
(positive: away from the sensor). Needs numpy and the vfield Python package.
Usage: python ray_bias.py DATA SPLIT FRAMES BANK [BANK ...]
"""
import sys

import numpy as np
import vfield


def main():
    data, split, frames, banks = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4:]
    ids = [l.strip() for l in open(f"{data}/ImageSets/{split}.txt", encoding="utf-8") if l.strip()][:frames]
    loaded = [vfield.FieldBank.load(b) for b in banks]
    stats = {b: {"p5": [], "min": [], "slide": []} for b in banks}
    cars = 0
    for fid in ids:
        pts = np.fromfile(f"{data}/training/velodyne/{fid}.bin", np.float32).reshape(-1, 4)
        bx = vfield.kitti_boxes(f"{data}/training/label_2/{fid}.txt", f"{data}/training/calib/{fid}.txt")
        for b, idx in zip(bx, vfield.points_in_boxes(pts, bx)):
            if len(idx) < 20:
                continue
            cars += 1
            obj = pts[idx]
            r0 = np.linalg.norm(obj[:, :3], axis=1)
            u = obj[:, :3] / r0[:, None]
            for name, bank in zip(banks, loaded):
                g = bank.group_of(b)
                for v in range(bank.variants):
                    out = bank.deform_object(obj, b, g, v)
                    r1 = np.linalg.norm(out[:, :3], axis=1)
                    st = stats[name]
                    st["p5"].append(np.percentile(r1, 5) - np.percentile(r0, 5))
                    st["min"].append(r1.min() - r0.min())
                    st["slide"].append(((out[:, :3] - obj[:, :3]) * u).sum(axis=1).mean())
    print(f"{cars} cars with >= 20 points in {len(ids)} frames of {split}")
    for name in banks:
        st = {k: np.array(v) for k, v in stats[name].items()}
        se = lambda a: a.std(ddof=1) / np.sqrt(len(a))
        print(f"{name}: 5th-percentile range {100 * st['p5'].mean():+.2f} cm (se {100 * se(st['p5']):.2f}), "
              f"nearest point {100 * st['min'].mean():+.2f} cm (se {100 * se(st['min']):.2f}), "
              f"mean slide {100 * st['slide'].mean():+.2f} cm (se {100 * se(st['slide']):.2f}), "
              f"{len(st['p5'])} car x variant pairs")


if __name__ == "__main__":
    main()
