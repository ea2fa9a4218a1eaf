"""Does a ray-constrained field make a car's nearest visible points nearer? For every Car of a KITTI-format split
with enough points, each bank deforms it (every variant of its group) and this prints how the car's near-surface
depth moves: the 5th percentile and the minimum of its points' ranges, and the mean signed slide of all its points
(positive: away from the sensor). Needs numpy and the vfield Python package.
Usage: python ray_bias.py DATA SPLIT FRAMES BANK [BANK ...]
"""
import sys

import numpy as np
import vfield


def calib(path):
    rows = {}
    for line in open(path, encoding="utf-8"):
        if ":" in line:
            k, v = line.split(":", 1)
            rows[k] = np.array([float(x) for x in v.split()])
    r0 = np.eye(4)
    r0[:3, :3] = rows["R0_rect"].reshape(3, 3)
    tr = np.eye(4)
    tr[:3, :4] = rows["Tr_velo_to_cam"].reshape(3, 4)
    return np.linalg.inv(r0 @ tr)  # rectified camera -> LiDAR


def boxes(label, velo_from_rect):
    out = []
    for line in open(label, encoding="utf-8"):
        f = line.split()
        if f[0] != "Car":
            continue
        h, w, l, x, y, z, ry = map(float, f[8:15])
        bottom = velo_from_rect @ np.array([x, y, z, 1.0])
        out.append([bottom[0], bottom[1], bottom[2] + h / 2, l, w, h, -(ry + np.pi / 2)])
    return np.array(out).reshape(-1, 7)


def in_box(pts, b):
    c, s = np.cos(b[6]), np.sin(b[6])
    d = pts[:, :3] - b[:3]
    lx = c * d[:, 0] + s * d[:, 1]
    ly = -s * d[:, 0] + c * d[:, 1]
    return (np.abs(lx) <= b[3] / 2) & (np.abs(ly) <= b[4] / 2) & (np.abs(d[:, 2]) <= b[5] / 2)


def main():
    data, split, frames, banks = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4:]
    ids = [l.strip() for l in open(f"{data}/ImageSets/{split}.txt", encoding="utf-8") if l.strip()][:frames]
    loaded = [vfield.FieldBank.load(b) for b in banks]
    stats = {b: {"p5": [], "min": [], "slide": []} for b in banks}
    cars = 0
    for fid in ids:
        pts = np.fromfile(f"{data}/training/velodyne/{fid}.bin", np.float32).reshape(-1, 4)
        bx = boxes(f"{data}/training/label_2/{fid}.txt", calib(f"{data}/training/calib/{fid}.txt"))
        for b in bx:
            m = in_box(pts, b)
            if m.sum() < 20:
                continue
            cars += 1
            obj = pts[m]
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
