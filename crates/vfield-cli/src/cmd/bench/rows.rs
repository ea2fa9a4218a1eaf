//! The benchmark's rows: the PointPillars block of the paper's Table 1 with the paper's numbers, the no-learn row,
//! the extra rows that run only when `--rows` names them, and the ids of the baselines and of Table 5's variants.

use anyhow::{Context, Result};

/// One row of the table.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    /// Its id (`--rows`, job names, metrics.json).
    pub id: &'static str,
    /// Its label in the report.
    pub label: &'static str,
    /// The paper's PointPillars numbers on real KITTI (Table 1; the no-learn row from Table 5): easy, mod., hard,
    /// ASR, Waymo AP, CrashD normal clean / crash, rare clean / crash. `None`: not reported.
    pub paper: [Option<f64>; 9],
}

const fn p(v: f64) -> Option<f64> {
    Some(v)
}

/// The rows, in the table's order.
pub const ROWS: [Row; 11] = [
    Row {
        id: "no-augm",
        label: "no augm.",
        paper: [p(70.00), p(61.88), p(56.23), None, p(30.68), p(1.79), p(0.93), p(3.92), p(2.33)],
    },
    Row {
        id: "no-obj-sampl",
        label: "no obj. sampl.",
        paper: [p(83.83), p(74.14), p(68.30), None, p(37.85), p(50.36), p(36.44), p(28.70), p(20.02)],
    },
    Row {
        id: "standard",
        label: "PointPillars (standard)",
        paper: [p(88.24), p(77.11), p(74.55), None, p(40.86), p(65.20), p(43.67), p(34.14), p(22.48)],
    },
    Row {
        id: "l2",
        label: "iter. grad. L2",
        paper: [p(86.24), p(76.92), p(73.84), p(95.9), p(39.86), p(58.65), p(41.86), p(35.92), p(23.69)],
    },
    Row {
        id: "chamfer",
        label: "Chamfer att.",
        paper: [p(87.15), p(77.05), p(74.07), p(99.8), p(40.54), p(56.84), p(39.56), p(36.29), p(24.73)],
    },
    Row {
        id: "generation",
        label: "advers. gener.",
        paper: [p(86.12), p(76.39), p(73.18), p(91.6), p(40.55), p(57.75), p(38.03), p(35.73), p(24.18)],
    },
    Row {
        id: "removal",
        label: "advers. remov.",
        paper: [p(86.51), p(76.85), p(74.04), p(86.1), p(40.32), p(66.52), p(48.88), p(41.42), p(28.10)],
    },
    Row {
        id: "vfield",
        label: "3D-VField",
        paper: [p(87.05), p(77.13), p(75.55), p(63.4), p(44.61), p(67.95), p(52.87), p(43.40), p(30.37)],
    },
    Row {
        id: "sn",
        label: "SN dom. adapt.",
        paper: [None, None, None, None, p(49.27), p(79.42), p(72.59), p(60.53), p(48.23)],
    },
    Row {
        id: "vfield-sn",
        label: "3D-VField + SN",
        paper: [None, None, None, None, p(51.32), p(92.14), p(87.28), p(86.26), p(76.42)],
    },
    // Table 5's "no learn" (its mod., ASR, Waymo, normal clean and rare crash; the rest not reported).
    Row {
        id: "no-learn",
        label: "unlearned ray fields (no-learn)",
        paper: [None, p(76.36), None, p(10.1), p(41.62), p(62.94), None, None, p(21.75)],
    },
];

/// Rows the paper does not have and the default table leaves out, run only when `--rows` names them, after the
/// table's rows.
pub const EXTRA_ROWS: [Row; 1] = [
    // The 3D-VField recipe with one bank for every seed: the variants of all the run's seeds' banks, pooled
    // (`vfield bank pool`), so that no training rests on the fields of one seed's detector.
    Row { id: POOL_ROW, label: "3D-VField, pooled bank (every seed's)", paper: [None; 9] },
];

/// The pooled-bank row's id.
pub const POOL_ROW: &str = "vfield-pool";

/// Every row the benchmark knows: the table's, then the extra ones.
pub fn known_rows() -> impl Iterator<Item = &'static Row> {
    ROWS.iter().chain(EXTRA_ROWS.iter())
}

/// The row of an id.
///
/// # Errors
/// An unknown id, listing the known ones.
pub fn row(id: &str) -> Result<Row> {
    known_rows().copied().find(|r| r.id == id).with_context(|| {
        format!("unknown row `{id}` (known: {})", known_rows().map(|r| r.id).collect::<Vec<_>>().join(", "))
    })
}

/// The adversarial baselines: row id and `vfield attack --method`.
pub const BASELINES: [&str; 4] = ["l2", "chamfer", "generation", "removal"];

/// Table 5's field variants (no-learn / unleash / ray / full), whose ASRs the report lists.
pub const TABLE5: [&str; 4] = ["no-learn", "unleash", "ray", "full"];
