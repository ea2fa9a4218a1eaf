"""Summarise scripts/tuning/variant.sh: per seed, the Table 1 columns (Car 3D AP R40: KITTI-like moderate at IoU 0.7,
Waymo-like at 0.5 through the transfer transform, CrashD-like normal / rare clean / crash at 0.7, visible) of the
standard, the 3D-VField and the variant row on the tuning sets, with the bootstrap 95 % intervals, and each row
minus the standard one; then the mean over the seeds. Standard library only.
Usage: python3 scripts/tuning/variant.py OUT NAME "SEED ..."
"""
import json
import os
import statistics
import sys

COLUMNS = [  # label, file, group, IoU, difficulty
    ("KITTI mod.", "kitti.json", None, 0.7, "moderate"),
    ("Waymo", "waymo.json", None, 0.5, "visible"),
    ("n. clean", "crashd_groups.json", "normal/clean", 0.7, "visible"),
    ("n. crash", "crashd_groups.json", "normal/crash", 0.7, "visible"),
    ("r. clean", "crashd_groups.json", "rare/clean", 0.7, "visible"),
    ("r. crash", "crashd_groups.json", "rare/crash", 0.7, "visible"),
]


def records(path, group):
    with open(path, encoding="utf-8") as f:
        d = json.load(f)
    if group is not None:
        d = d[group]
    b = d["bootstrap"]
    # vfield eval --json: {"bootstrap": {"sets": [[...]]}}; --groups-json: {"bootstrap": [...]}
    return b["sets"][0] if isinstance(b, dict) else b


def ap(eval_dir, column):
    _, name, group, iou, difficulty = column
    for r in records(os.path.join(eval_dir, name), group):
        if r["class"] == "Car" and r["metric"] == "3d" and r["iou"] == iou and r["difficulty"] == difficulty:
            return r["ap_r40"], r["ap_r40_ci"]["lo"], r["ap_r40_ci"]["hi"]
    raise SystemExit(f"{eval_dir}/{name}: no Car 3d AP at IoU {iou}, {difficulty}")


def main():
    out, name, seeds = sys.argv[1], sys.argv[2], sys.argv[3].split()
    rows = ["standard", "vfield", name]
    table = {}
    for s in seeds:
        for r in rows:
            table[r, s] = [ap(os.path.join(out, "jobs", f"eval-{r}-s{s}"), c) for c in COLUMNS]
    head = "| row | seed | " + " | ".join(c[0] for c in COLUMNS) + " |"
    print(head)
    print("|" + "---|" * (len(COLUMNS) + 2))
    for s in seeds:
        for r in rows:
            cells = [f"{v:.2f} [{lo:.1f}, {hi:.1f}]" for v, lo, hi in table[r, s]]
            print(f"| {r} | {s} | " + " | ".join(cells) + " |")
    print()
    print("Minus the standard row (per seed, then the mean):")
    print()
    print(head.replace("| seed |", "| seeds |"))
    print("|" + "---|" * (len(COLUMNS) + 2))
    for r in rows[1:]:
        cells = []
        for i in range(len(COLUMNS)):
            d = [table[r, s][i][0] - table["standard", s][i][0] for s in seeds]
            cells.append(f"{statistics.mean(d):+.2f} ({' / '.join(f'{x:+.2f}' for x in d)})")
        print(f"| {r} | {' '.join(seeds)} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
