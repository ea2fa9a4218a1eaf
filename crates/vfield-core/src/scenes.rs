//! The objects a field deforms, planned once: every object of the attacked class with at least `min_points`
//! points inside its box, its group, and its [`DeformPlan`] (which points, roots, weights, rays). A plan depends
//! on the points and the box only, so it serves every step; the displacements of a step and the gradient of the
//! fields are the plan's forward and its vector-Jacobian product ([`DeformPlan::vjp`]).

use nalgebra::Point3;
use vfield_detect::Sample;
use vfield_geom::{Bins, Box3, DeformPlan, FieldError, FieldIndex, FieldParams, VectorField};

/// One deformable object.
#[derive(Debug, Clone)]
pub struct Target {
    /// Its index among the frame's boxes.
    pub object: usize,
    /// Its box (the ground truth the adversarial loss compares proposals with).
    pub box3: Box3,
    /// Its group (the field bin).
    pub group: usize,
    /// Its plan.
    pub plan: DeformPlan,
}

/// A frame and its deformable objects.
#[derive(Debug, Clone)]
pub struct Scene {
    /// The frame's points.
    pub points: Vec<[f32; 4]>,
    /// Its deformable objects.
    pub targets: Vec<Target>,
}

impl Scene {
    /// The boxes of the targets (what the adversarial loss looks for).
    #[must_use]
    pub fn target_boxes(&self) -> Vec<Box3> {
        self.targets.iter().map(|t| t.box3).collect()
    }

    /// The per-point displacements of the scene, `[points, 3]` row-major (zero outside the targets), with
    /// `fields[g]` deforming the targets of group `g`.
    ///
    /// # Errors
    /// [`FieldError::LengthMismatch`] for a field of another lattice.
    pub fn displacements(&self, fields: &[VectorField]) -> Result<Vec<f32>, FieldError> {
        let mut d = vec![0.0f32; 3 * self.points.len()];
        for t in &self.targets {
            let Some(field) = fields.get(t.group) else { continue };
            for (&i, m) in t.plan.point_indices.iter().zip(t.plan.displacements(field)?) {
                for k in 0..3 {
                    d[3 * i as usize + k] += m[k];
                }
            }
        }
        Ok(d)
    }

    /// Adds `dL/dv` of every target's field to `grads[g]` (3 per root), from `grad_d`, the gradient of the loss
    /// with respect to this scene's displacements (`[points, 3]` row-major).
    ///
    /// # Errors
    /// [`FieldError::LengthMismatch`] when the sizes do not fit.
    pub fn field_gradients(
        &self,
        fields: &[VectorField],
        grad_d: &[f32],
        grads: &mut [Vec<f64>],
    ) -> Result<(), FieldError> {
        for t in &self.targets {
            let (Some(field), Some(acc)) = (fields.get(t.group), grads.get_mut(t.group)) else { continue };
            let rows: Vec<[f32; 3]> = t
                .plan
                .point_indices
                .iter()
                .map(|&i| {
                    let o = 3 * i as usize;
                    [
                        grad_d.get(o).copied().unwrap_or(0.0),
                        grad_d.get(o + 1).copied().unwrap_or(0.0),
                        grad_d.get(o + 2).copied().unwrap_or(0.0),
                    ]
                })
                .collect();
            t.plan.vjp(field, &rows, acc)?;
        }
        Ok(())
    }
}

/// The eligible objects of a sample: `(object index, indices of its points)` for boxes of class `class` with at
/// least `min_points` points inside.
#[must_use]
pub fn eligible(sample: &Sample, class: usize, min_points: usize) -> Vec<(usize, Vec<u32>)> {
    let inside = vfield_geom::points_in_boxes(&sample.points, &sample.boxes, 0.0);
    inside
        .into_iter()
        .enumerate()
        .filter(|(i, idx)| sample.classes.get(*i) == Some(&class) && idx.len() >= min_points.max(1))
        .collect()
}

/// The values a grouping looks at, over the eligible objects of every sample (quantile bins are fitted to them).
#[must_use]
pub fn grouping_values(
    samples: &[Sample],
    bins_by: &Bins,
    class: usize,
    min_points: usize,
    origin: &Point3<f64>,
) -> Vec<f64> {
    samples
        .iter()
        .flat_map(|s| {
            eligible(s, class, min_points)
                .into_iter()
                .map(move |(i, idx)| bins_by.value_of(&s.boxes[i], origin, idx.len()))
        })
        .collect()
}

/// Plans every eligible object of every sample, in parallel.
#[must_use]
pub fn plan_scenes(
    samples: &[Sample],
    index: &FieldIndex,
    params: &FieldParams,
    bins: &Bins,
    class: usize,
    min_points: usize,
    origin: &Point3<f64>,
) -> Vec<Scene> {
    use rayon::prelude::*;
    samples
        .par_iter()
        .map(|s| {
            let targets = eligible(s, class, min_points)
                .into_iter()
                .map(|(i, idx)| {
                    let b = s.boxes[i];
                    Target {
                        object: i,
                        box3: b,
                        group: bins.bin_of(&b, origin, idx.len()),
                        plan: index.plan_indices(&s.points, &idx, &b, origin, params),
                    }
                })
                .collect();
            Scene { points: s.points.clone(), targets }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use vfield_geom::rng::SplitMix64;

    /// The learner's displacements are the geometry's: applying them to the points gives the points that
    /// vfield-geom's own deformation of each object gives, to 1e-6.
    #[test]
    fn scene_displacements_equal_the_geometrys_deformation() {
        let params = FieldParams::default();
        let index = FieldIndex::new(&params).unwrap();
        let boxes = vec![
            Box3::new([12.0, 3.0, -0.9], [3.9, 1.6, 1.5], 0.4),
            Box3::new([20.0, -6.0, -0.9], [4.3, 1.8, 1.6], -2.0),
        ];
        let mut rng = SplitMix64::new(2);
        let mut points = Vec::new();
        for b in &boxes {
            for _ in 0..300 {
                let q = Point3::new(rng.uniform(-1.9, 1.9), rng.uniform(-0.75, 0.75), rng.uniform(-0.7, 0.7));
                let p = b.velo_from_local(&q);
                points.push([p.x as f32, p.y as f32, p.z as f32, 0.4]);
            }
        }
        points.push([4.0, 0.0, -1.7, 0.2]);
        let sample = Sample { id: "s".into(), points: points.clone(), boxes: boxes.clone(), classes: vec![0, 0] };
        let bins = Bins::relative_rotation(4);
        let scene = &plan_scenes(&[sample], &index, &params, &bins, 0, 5, &Point3::origin())[0];
        assert_eq!(scene.targets.len(), 2);
        let fields: Vec<VectorField> = (0..4).map(|g| VectorField::random_uniform(index.lattice(), 0.3, g)).collect();
        let d = scene.displacements(&fields).unwrap();
        let mut expected = points.clone();
        for t in &scene.targets {
            index.deform(&fields[t.group], &mut expected, &t.box3, &Point3::origin(), &params).unwrap();
        }
        for (i, (p, e)) in points.iter().zip(&expected).enumerate() {
            for k in 0..3 {
                assert!((p[k] + d[3 * i + k] - e[k]).abs() <= 1e-6, "point {i} axis {k}");
            }
        }
        assert_eq!(&d[3 * 600..], &[0.0, 0.0, 0.0], "the ground point does not move");
    }
}
