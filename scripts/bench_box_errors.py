"""Summarise scripts/bench_box_errors.sh's `vfield eval --box-errors-json` outputs: per set and row, the APs, the
oracle 3D APs with the matched boxes' vertical extent, and their range along the view ray, from the ground truth,
the median absolute box errors and the signed mean along the view ray (positive: the box lies farther from the
sensor than the ground truth) with its standard error over the matched boxes, each the mean over the seeds with
the seeds' own values. Standard library only.
Usage: python3 scripts/bench_box_errors.py OUT "ROW ..." "SEED ..."
"""
import json
import statistics
import sys

PARAMS = ["across the ray", "along the ray", "bottom", "top", "length", "width", "height"]


def parse(path):
    with open(path, encoding="utf-8") as f:
        car = next(c for c in json.load(f)["classes"] if c["errors"]["class"] == "Car")
    stats = {s["name"]: s for s in car["errors"]["stats"]}
    out = {}
    for p in PARAMS:
        if stats[p]["median_abs"] is None:
            raise SystemExit(f"{path}: no matched pair, no box error for {p!r}")
        out[p] = stats[p]["median_abs"]
        out[p + " (signed mean)"] = stats[p]["mean"]
    oracles = {o["oracles"]: (o["bev_r40"], o["box3d_r40"]) for o in car["oracles"]}
    out["ap"] = oracles["as predicted"]
    out["ap_vertical"] = oracles["vertical (bottom, height)"]
    out["ap_range"] = oracles["range (along the ray)"]
    out["matched"] = car["errors"]["matched"]
    # The standard error of the signed mean along the ray (older JSONs have no `std`).
    sd = stats["along the ray"].get("std")
    out["along se"] = None if sd is None else sd / max(out["matched"], 1) ** 0.5
    return out


def se_cell(values):
    """The standard error of the seeds' mean of signed means, sqrt(sum se^2) / k, with each seed's own se."""
    if any(v is None for v in values):
        return "n/a"
    mean_se = sum(v * v for v in values) ** 0.5 / len(values)
    return f"{100.0 * mean_se:.1f} ({' / '.join(f'{100.0 * v:.1f}' for v in values)})"


def cell(values, scale=1.0, digits=2):
    vals = [v * scale for v in values]
    mean = statistics.mean(vals)
    return f"{mean:.{digits}f} ({' / '.join(f'{v:.{digits}f}' for v in vals)})"


def main():
    out, rows, seeds = sys.argv[1], sys.argv[2].split(), sys.argv[3].split()
    names = {"kitti": "KITTI-like val, moderate", "clean": "CrashD-like normal clean, visible",
             "crash": "CrashD-like normal crash, visible"}
    for group, title in names.items():
        print(f"\n### {title}\n")
        print("| row | BEV AP | 3D AP | 3D AP, vertical from GT | 3D AP, range from GT | median abs along the ray (cm) "
              "| along the ray, signed mean (cm) | its standard error (cm) | across the ray (cm) | bottom (cm) "
              "| top (cm) | length (cm) |")
        print("|---|---|---|---|---|---|---|---|---|---|---|---|")
        for row in rows:
            try:
                ds = [parse(f"{out}/{row}-s{s}-{group}.json") for s in seeds]
            except FileNotFoundError:
                continue
            cols = [cell([d["ap"][0] for d in ds]), cell([d["ap"][1] for d in ds]),
                    cell([d["ap_vertical"][1] for d in ds]), cell([d["ap_range"][1] for d in ds])]
            cols += [cell([d[p] for d in ds], 100.0, 1) for p in ["along the ray", "along the ray (signed mean)"]]
            cols.append(se_cell([d["along se"] for d in ds]))
            cols += [cell([d[p] for d in ds], 100.0, 1) for p in ["across the ray", "bottom", "top", "length"]]
            print(f"| {row} | " + " | ".join(cols) + " |")


if __name__ == "__main__":
    main()
