//! Pooling banks: the variants of several banks, learned against different detectors (for example one bank per
//! training seed's standard detector), as one bank whose `N` is the sum of theirs. Augmenting with a pooled bank
//! draws each object's variant from all of them, so a training no longer rests on the fields one detector taught.
//!
//! The banks must apply their fields the same way (every [`vfield_geom::FieldParams`] entry, the grouping and its
//! edges, the class, `min_points`, the Table 5 kind) and have been learned on as many frames. Each variant keeps its
//! stats and names the detector it was learned against ([`crate::VariantStats::detector`]); the pooled bank is
//! format version 3, so that a reader of an older version refuses it rather than reporting one detector for all.

use std::path::{Path, PathBuf};

use crate::bank::FieldBank;
use crate::error::{BankError, MergeProblem};
use crate::meta::{BankMeta, DetectorInfo, POOLED, VariantStats};

/// The banks' variants as one bank, in the order given: variant `n` of the result is variant `n - (the variants
/// of the banks before)` of its bank, for every group. Pooling pooled banks keeps their variants' detectors.
///
/// # Errors
/// [`BankError::Merge`] naming the bank that does not fit: fewer than two banks, a bank that applies its fields
/// otherwise than the first (the first differing metadata key is named), one without per-variant stats (a hand-made
/// bank), or a variant already pooled (the same detector and seed twice, e.g. a bank given twice); and the bank's
/// own checks.
pub fn pool(banks: &[(PathBuf, FieldBank)]) -> Result<FieldBank, BankError> {
    let err = |path: &Path, problem: MergeProblem| BankError::Merge { path: path.to_path_buf(), problem };
    let [(first_path, first), ..] = banks else {
        return Err(err(Path::new("<no banks>"), MergeProblem::PoolOfOne { banks: banks.len() }));
    };
    if banks.len() < 2 {
        return Err(err(first_path, MergeProblem::PoolOfOne { banks: 1 }));
    }
    let mut stats: Vec<VariantStats> = Vec::new();
    let mut sources = Vec::new();
    for (path, b) in banks {
        let m = b.meta();
        if m.stats.len() != b.variants() {
            return Err(err(path, MergeProblem::NoStats { variants: b.variants(), stats: m.stats.len() }));
        }
        if let Some(key) = differing_key(first.meta(), m) {
            return Err(err(path, MergeProblem::PoolDiffers { key, first: first_path.clone() }));
        }
        let from = stats.len();
        for (n, st) in m.stats.iter().enumerate() {
            let detector = m.detector_of(n).clone();
            if stats.iter().any(|s| s.seed == st.seed && s.detector.as_ref() == Some(&detector)) {
                return Err(err(path, MergeProblem::PooledTwice { variant: n, seed: st.seed }));
            }
            stats.push(VariantStats { detector: Some(detector), ..st.clone() });
        }
        sources.push(format!(
            "# variants {from}..{}: {} (learned against {})\n{}",
            stats.len(),
            path.display(),
            detector_names(&stats, from),
            m.learn_config.trim_end()
        ));
    }
    let n = stats.len();
    let fields = (0..first.groups())
        .flat_map(|g| banks.iter().flat_map(move |(_, b)| b.fields()[g * b.variants()..(g + 1) * b.variants()].iter()))
        .cloned()
        .collect();
    let meta = BankMeta {
        variants: n,
        detector: DetectorInfo { config: POOLED.to_string(), weights_sha256: String::new() },
        stats,
        learn_config: sources.join("\n"),
        ..first.meta().clone()
    };
    FieldBank::new(meta, fields)
}

/// The detectors of the variants pooled so far from `from` on, each named once in order (one for a bank learned
/// against one detector; several for a pooled one), for the bank's comment line.
fn detector_names(stats: &[VariantStats], from: usize) -> String {
    let mut names: Vec<&str> = Vec::new();
    for d in stats[from..].iter().filter_map(|s| s.detector.as_ref()) {
        if !names.contains(&d.config.as_str()) {
            names.push(&d.config);
        }
    }
    names.join(", ")
}

/// The first metadata key whose value differs between two banks in what decides how their fields apply and what
/// they are (everything but the detector, the stats, the variant count and the learning configuration).
fn differing_key(a: &BankMeta, b: &BankMeta) -> Option<&'static str> {
    let (p, q) = (&a.params, &b.params);
    let checks: [(&'static str, bool); 15] = [
        ("t", p.t == q.t),
        ("default_box", p.default_box == q.default_box),
        ("eps", p.eps == q.eps),
        ("k", p.k == q.k),
        ("aggregation", p.aggregation == q.aggregation),
        ("ray_constraint", p.ray_constraint == q.ray_constraint),
        ("clamp", p.clamp == q.clamp),
        ("box_margin", p.box_margin == q.box_margin),
        ("slide", p.slide == q.slide),
        ("grouping", a.bins.by == b.bins.by),
        ("bin_edges", a.bins.edges == b.bins.edges),
        ("class", a.class == b.class),
        ("min_points", a.min_points == b.min_points),
        ("variant_kind", a.variant_kind == b.variant_kind),
        ("frames", a.frames == b.frames),
    ];
    checks.iter().find(|(_, same)| !same).map(|(k, _)| *k)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;
    use vfield_geom::field::Lattice;
    use vfield_geom::{Bins, Box3, FieldParams, VectorField};

    fn bank(variants: usize, seed0: u64, detector: &str) -> FieldBank {
        let mut meta = BankMeta::new(FieldParams::default(), Bins::relative_rotation(3), variants, "Car");
        meta.detector = DetectorInfo { config: detector.into(), weights_sha256: format!("{detector}-sha") };
        meta.frames = 300;
        meta.learn_config = format!("name = \"{detector}\"\n");
        meta.stats = (0..variants as u64)
            .map(|v| VariantStats {
                seed: seed0 + v,
                epochs: 5,
                final_l_adv: 0.25 * v as f64,
                final_asr: Some(10.0 + v as f64),
                detector: None,
            })
            .collect();
        let lattice = Lattice::new(&meta.params).unwrap();
        let fields =
            (0..3 * variants as u64).map(|i| VectorField::random_uniform(&lattice, 0.3, seed0 * 100 + i)).collect();
        FieldBank::new(meta, fields).unwrap()
    }

    #[test]
    fn a_pooled_bank_holds_every_variant_with_its_detector_and_reads_back_bit_for_bit() {
        let (a, b) = (bank(2, 10, "det-a"), bank(3, 20, "det-b"));
        let p = pool(&[("a.safetensors".into(), a.clone()), ("b.safetensors".into(), b.clone())]).unwrap();
        assert_eq!((p.groups(), p.variants()), (3, 5));
        for g in 0..3 {
            for n in 0..5 {
                let want = if n < 2 { a.field(g, n) } else { b.field(g, n - 2) };
                assert_eq!(p.field(g, n).unwrap(), want.unwrap(), "group {g}, variant {n}");
            }
        }
        let m = p.meta();
        assert_eq!(m.format_version(), 3);
        assert_eq!(m.detector.config, POOLED);
        let names: Vec<&str> = (0..5).map(|n| m.detector_of(n).config.as_str()).collect();
        assert_eq!(names, ["det-a", "det-a", "det-b", "det-b", "det-b"]);
        assert_eq!(m.stats.iter().map(|s| s.seed).collect::<Vec<_>>(), [10, 11, 20, 21, 22]);
        assert_eq!(m.stats[3].final_asr, Some(11.0));
        assert!(m.learn_config.starts_with("# variants 0..2: a.safetensors (learned against det-a)\nname = \"det-a\""));
        assert!(m.learn_config.contains("# variants 2..5: b.safetensors (learned against det-b)\nname = \"det-b\""));
        // The file says it, and reads back to the same bank, bytes and all.
        let bytes = p.to_bytes();
        let back = FieldBank::from_bytes(&bytes, Path::new("p")).unwrap();
        assert_eq!(back.meta(), p.meta());
        assert_eq!(back.to_bytes(), bytes);
        let s = m.to_strings();
        assert_eq!(s["format_version"], "3");
        assert_eq!(s["variant_detector_sha256"], r#"["det-a-sha","det-a-sha","det-b-sha","det-b-sha","det-b-sha"]"#);
        // A pooled variant deforms an object exactly as it did in its own bank.
        let obj = Box3::new([10.0, 2.0, -1.0], [4.2, 1.7, 1.5], 0.4);
        let pts: Vec<[f32; 4]> =
            (0..40u8).map(|i| [8.5 + 0.07 * f32::from(i), 1.3 + 0.03 * f32::from(i), -1.5, 0.2]).collect();
        let o = Point3::origin();
        let g = a.group_of(&obj, &o, pts.len());
        let (mut x, mut y) = (pts.clone(), pts.clone());
        let rx = b.deform_object(&mut x, &obj, g, 1, &o, None).unwrap();
        let ry = p.deform_object(&mut y, &obj, g, 3, &o, None).unwrap();
        assert_eq!((x, rx), (y, ry));
        assert!(rx.moved > 0, "the test object must be deformed: {rx:?}");
        // Pooling a pooled bank keeps its variants' detectors.
        let c = bank(1, 30, "det-c");
        let pp = pool(&[("p".into(), p.clone()), ("c".into(), c)]).unwrap();
        let names: Vec<&str> = (0..6).map(|n| pp.meta().detector_of(n).config.as_str()).collect();
        assert_eq!(names, ["det-a", "det-a", "det-b", "det-b", "det-b", "det-c"]);
        assert!(pp.meta().learn_config.contains("(learned against det-a, det-b)"));
    }

    #[test]
    fn pooling_refuses_banks_that_do_not_fit_and_names_them() {
        let (a, b) = (bank(2, 10, "det-a"), bank(2, 20, "det-b"));
        let named = |banks: &[(&str, &FieldBank)]| {
            let v: Vec<(PathBuf, FieldBank)> = banks.iter().map(|(p, b)| (PathBuf::from(p), (*b).clone())).collect();
            pool(&v).unwrap_err().to_string()
        };
        assert_eq!(pool(&[]).unwrap_err().to_string(), "<no banks>: 0 banks: pooling takes two or more");
        assert_eq!(named(&[("a", &a)]), "a: 1 banks: pooling takes two or more");
        // The same bank twice: its variants would be drawn twice as often.
        assert_eq!(
            named(&[("a", &a), ("a2", &a)]),
            "a2: variant 0 (seed 10) is already pooled, from the same detector"
        );
        // Another eps: the fields apply otherwise.
        let mut m = b.meta().clone();
        m.params.eps = 0.6;
        let wide = FieldBank::new(m, b.fields().to_vec()).unwrap();
        assert_eq!(named(&[("a", &a), ("wide", &wide)]), "wide: its `eps` differs from a's");
        // Other bins.
        let mut m = b.meta().clone();
        m.bins = Bins::relative_rotation(3);
        m.bins.edges[1] += 0.1;
        let shifted = FieldBank::new(m, b.fields().to_vec()).unwrap();
        assert_eq!(named(&[("a", &a), ("s", &shifted)]), "s: its `bin_edges` differs from a's");
        // A hand-made bank without stats.
        let mut m = b.meta().clone();
        m.stats.clear();
        let bare = FieldBank::new(m, b.fields().to_vec()).unwrap();
        assert_eq!(
            named(&[("a", &a), ("bare", &bare)]),
            "bare: 2 variants but 0 stats: a bank without per-variant stats (hand-made?) cannot say its detectors"
        );
    }

    #[test]
    fn per_variant_detectors_need_version_3_and_both_lists() {
        let p = pool(&[("a".into(), bank(1, 1, "x")), ("b".into(), bank(1, 2, "y"))]).unwrap();
        let s: std::collections::HashMap<String, String> = p.meta().to_strings().into_iter().collect();
        let mut v2 = s.clone();
        v2.insert("format_version".into(), "2".into());
        let e = BankMeta::from_strings(&v2).unwrap_err();
        assert_eq!(e.key, "variant_detector_config");
        assert!(e.to_string().contains("pooled banks are version 3"), "{e}");
        let mut half = s.clone();
        half.remove("variant_detector_sha256");
        assert_eq!(BankMeta::from_strings(&half).unwrap_err().key, "variant_detector_sha256");
        let mut short = s.clone();
        short.insert("variant_detector_config".into(), r#"["x"]"#.into());
        assert!(BankMeta::from_strings(&short).unwrap_err().to_string().contains("differ in length"));
        // A version-3 reader still reads the older versions' banks as they were.
        let one = bank(2, 5, "z");
        assert_eq!(one.meta().format_version(), 1);
        assert_eq!(FieldBank::from_bytes(&one.to_bytes(), Path::new("one")).unwrap().meta(), one.meta());
    }
}
