"""Summarise scripts/tuning/paired.sh: for each Table 1 column (as scripts/tuning/variant.py), ROW minus BASE
averaged over the seeds, with its 95 % interval over frames (the paired bootstrap of `vfield eval --pair`) and
over seeds (Student's t on the per-seed differences), and the seeds where ROW is ahead. Standard library only.
Usage: python3 scripts/tuning/paired.py OUT BASE ROW "SEED ..."
"""
import json
import os
import statistics
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from variant import COLUMNS, ap  # noqa: E402

T975 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262}
PAIRED = {"kitti.json": "kitti.json", "waymo.json": "waymo.json", "crashd_groups.json": "crashd.json"}


def over_frames(folder, column):
    _, name, group, iou, difficulty = column
    with open(os.path.join(folder, PAIRED[name]), encoding="utf-8") as f:
        d = json.load(f)
    block = d["all"] if group is None else d["groups"][group]
    for r in block["rows"]:
        if r["class"] == "Car" and r["metric"] == "3d" and r["iou"] == iou and r["difficulty"] == difficulty:
            return r["ap_r40"], r["ap_r40_ci"]["lo"], r["ap_r40_ci"]["hi"]
    raise SystemExit(f"{folder}/{PAIRED[name]}: no Car 3d difference at IoU {iou}, {difficulty}")


def main():
    out, base, row, seeds = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4].split()
    folder = os.path.join(out, f"paired-{row}-vs-{base}")
    print(f"{row} minus {base} on the tuning sets, seeds {' '.join(seeds)} (Car 3D AP R40):")
    print()
    print("| column | mean | 95 % over frames | per seed | 95 % over seeds | seeds ahead |")
    print("|---|---:|---|---|---|---:|")
    for c in COLUMNS:
        d = [ap(os.path.join(out, "jobs", f"eval-{row}-s{s}"), c)[0] - ap(os.path.join(out, "jobs", f"eval-{base}-s{s}"), c)[0]
             for s in seeds]
        mean, lo, hi = over_frames(folder, c)
        if abs(mean - statistics.mean(d)) > 1e-6:
            raise SystemExit(f"{c[0]}: the paired mean {mean} is not the seeds' mean {statistics.mean(d)}")
        seeds_ci = "-"
        if len(d) > 1:
            h = T975[len(d) - 1] * statistics.stdev(d) / len(d) ** 0.5
            seeds_ci = f"[{mean - h:+.1f}, {mean + h:+.1f}]"
        per = " / ".join(f"{x:+.2f}" for x in d)
        bold = "**" if lo > 0 or hi < 0 else ""
        print(f"| {c[0]} | {bold}{mean:+.2f}{bold} | [{lo:+.1f}, {hi:+.1f}] | {per} | {seeds_ci} | "
              f"{sum(x > 0 for x in d)}/{len(d)} |")


if __name__ == "__main__":
    main()
