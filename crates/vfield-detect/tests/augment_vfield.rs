//! The `vfield` step of the augmentation pipeline, through `Augmentor` as the config builds it (a bank file on
//! disk): it moves only points inside the chosen objects' boxes, only along their view rays and at most eps,
//! never adds or removes a point, deforms one object per scene by default (a share with `fraction`), and the same
//! pipeline seed gives the same bytes. Property-tested over scenes, fields and seeds.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use proptest::prelude::*;
use vfield_bank::{BankMeta, FieldBank};
use vfield_detect::Config;
use vfield_detect::augment::Augmentor;
use vfield_detect::config::AugmentStep;
use vfield_detect::model::voxel::PillarGrid;
use vfield_geom::{Bins, FieldIndex, FieldParams, VectorField};

fn bank_file(dir: &std::path::Path, seed: u64) -> std::path::PathBuf {
    let params = FieldParams::default();
    let index = FieldIndex::new(&params).unwrap();
    let (g, n) = (4, 2);
    let fields: Vec<VectorField> =
        (0..g * n).map(|i| VectorField::random_uniform(index.lattice(), params.eps, seed * 100 + i as u64)).collect();
    let bank = FieldBank::new(BankMeta::new(params, Bins::relative_rotation(g), n, "Car"), fields).unwrap();
    let path = dir.join(format!("bank-{seed}.safetensors"));
    bank.save(&path).unwrap();
    path
}

fn augmentor(bank: &std::path::Path, fraction: Option<f64>) -> Augmentor {
    let cfg = Config::builtin("tiny").unwrap();
    let steps = [AugmentStep::Vfield { bank: bank.to_path_buf(), fraction }];
    Augmentor::new(&steps, PillarGrid::new(&cfg.model.voxel), &["Car".to_string()], None, Vec::new()).unwrap()
}

/// Which boxes hold a moved point, checking every moved point on the way: inside a box of the clean scene,
/// moved along its own ray from the sensor (cross product ~ 0) by at most eps.
fn moved_boxes(before: &vfield_detect::Sample, after: &vfield_detect::Sample) -> std::collections::BTreeSet<usize> {
    assert_eq!(before.points.len(), after.points.len(), "a deformation never adds or removes a point");
    assert_eq!(before.boxes, after.boxes, "the boxes stay");
    let mut owners = std::collections::BTreeSet::new();
    for (p, q) in before.points.iter().zip(&after.points) {
        if p == q {
            continue;
        }
        assert_eq!(p[3], q[3], "intensity kept");
        let pp = nalgebra::Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
        let owner = before.boxes.iter().position(|b| b.contains(&pp, 1e-6)).expect("a moved point outside every box");
        owners.insert(owner);
        let a = pp.coords;
        let d = nalgebra::Vector3::new(f64::from(q[0] - p[0]), f64::from(q[1] - p[1]), f64::from(q[2] - p[2]));
        assert!(d.norm() <= 0.3 + 1e-5, "moved {} m", d.norm());
        assert!(a.cross(&d).norm() <= 1e-4 * a.norm().max(1.0), "moved off its ray: {d:?} at {a:?}");
    }
    owners
}

#[test]
fn one_object_per_scene_by_default_a_share_with_fraction() {
    let dir = tempfile::tempdir().unwrap();
    let bank = bank_file(dir.path(), 1);
    let scene = common::scene("000000", 3, 5);
    assert_eq!(scene.boxes.len(), 3);
    let one = augmentor(&bank, None);
    assert_eq!(one.step_names(), ["vfield"]);
    let mut hits = std::collections::BTreeSet::new();
    for seed in 0..12 {
        let mut s = scene.clone();
        one.apply(&mut s, seed).unwrap();
        let owners = moved_boxes(&scene, &s);
        assert_eq!(owners.len(), 1, "seed {seed}: one object per scene");
        hits.extend(owners);
    }
    assert_eq!(hits.len(), 3, "every object gets its turn over seeds");
    let all = augmentor(&bank, Some(1.0));
    let mut s = scene.clone();
    all.apply(&mut s, 0).unwrap();
    assert_eq!(moved_boxes(&scene, &s).len(), 3, "fraction 1: every object");
    let none = augmentor(&bank, Some(0.0));
    let mut s = scene.clone();
    none.apply(&mut s, 0).unwrap();
    assert_eq!(s, scene, "fraction 0: nothing");
    // Bad configs are errors that name the problem.
    let cfg = Config::builtin("tiny").unwrap();
    let grid = PillarGrid::new(&cfg.model.voxel);
    let bad = [AugmentStep::Vfield { bank: bank.clone(), fraction: Some(1.5) }];
    assert!(Augmentor::new(&bad, grid, &["Car".to_string()], None, Vec::new()).is_err());
    let wrong_class = [AugmentStep::Vfield { bank: bank.clone(), fraction: None }];
    let err = Augmentor::new(&wrong_class, grid, &["Pedestrian".to_string()], None, Vec::new()).unwrap_err();
    assert!(err.to_string().contains("not a detected class"), "{err}");
    let missing = [AugmentStep::Vfield { bank: dir.path().join("nope.safetensors"), fraction: None }];
    let err = Augmentor::new(&missing, grid, &["Car".to_string()], None, Vec::new()).unwrap_err();
    assert!(err.to_string().contains("nope.safetensors"), "{err}");
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    #[test]
    fn the_step_slides_points_along_rays_inside_boxes_only(scene_seed in 0u64..1000, bank_seed in 0u64..3, seed in any::<u64>(), cars in 1usize..4) {
        let dir = tempfile::tempdir().unwrap();
        let bank = bank_file(dir.path(), bank_seed);
        let scene = common::scene("000001", cars, scene_seed);
        let aug = augmentor(&bank, None);
        let mut a = scene.clone();
        aug.apply(&mut a, seed).unwrap();
        let owners = moved_boxes(&scene, &a);
        prop_assert!(owners.len() <= 1);
        let mut b = scene.clone();
        aug.apply(&mut b, seed).unwrap();
        prop_assert_eq!(a, b, "same seed, same bytes");
    }
}
