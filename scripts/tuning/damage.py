"""Each CrashD fine group's crash / clean change of 3D AP R40 (IoU 0.7, `visible`) from `vfield eval
--groups-json`, beside the paper's PointPillars (supp. Table 11). Usage: python3 damage.py GROUPS_JSON."""
import json
import sys

groups = json.load(open(sys.argv[1]))
# (clean light, moderate, hard, crash light, moderate, hard): supp. Table 11, PointPillars baseline.
PAPER = {
    ("normal", "linear"): (59.6, 64.4, 60.6, 46.5, 33.8, 28.6),
    ("normal", "tbone"): (65.5, 73.7, 67.3, 57.9, 54.9, 40.2),
    ("rare", "linear"): (33.5, 33.8, 27.7, 26.7, 22.9, 15.4),
    ("rare", "tbone"): (37.5, 35.1, 37.3, 31.2, 23.3, 15.4),
}


def ap(name):
    for r in groups[name].get("bootstrap") or groups[name]["metrics"]:
        if r["metric"] == "3d" and r["difficulty"] == "visible" and abs(r["iou"] - 0.7) < 1e-6:
            return r["ap_r40"], r["num_gt"]
    raise KeyError(name)


def change(clean, crash):
    return 100.0 * (crash / clean - 1.0) if clean else float("nan")


for kind in ("normal", "rare"):
    for damage in ("linear", "tbone"):
        cells = []
        for i, intensity in enumerate(("light", "moderate", "hard")):
            (c, n), (x, _) = ap(f"{kind}/{damage}/{intensity}/clean"), ap(f"{kind}/{damage}/{intensity}/crash")
            p = PAPER[(kind, damage)]
            cells.append(f"{intensity} {c:5.1f} -> {x:5.1f} ({change(c, x):+4.0f} %, paper {change(p[i], p[3 + i]):+3.0f} %, {n} cars)")
        print(f"{kind:6} {damage:6} " + " | ".join(cells))
for kind in ("normal", "rare"):
    (c, n), (x, _) = ap(f"{kind}/clean"), ap(f"{kind}/crash")
    print(f"{kind}: clean {c:.2f} -> crash {x:.2f} ({change(c, x):+.0f} %, {n} cars)")
