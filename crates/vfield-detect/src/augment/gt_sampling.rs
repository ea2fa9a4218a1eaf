//! GT-database object sampling (OpenPCDet's `gt_database` and `DataBaseSampler`): objects copied from other
//! training frames at their own place (so their rays stay the sensor's), set down on the scene's ground.

use vfield_geom::Box3;
use vfield_geom::rng::SplitMix64;

use crate::config::SampleGroup;
use crate::data::Sample;

/// One object of the GT database: its box and the points inside it, where they were in their own scene.
#[derive(Debug, Clone, PartialEq)]
pub struct DbObject {
    /// Source frame id.
    pub frame: String,
    /// Class index.
    pub class: usize,
    /// The box.
    pub box3: Box3,
    /// Its points.
    pub points: Vec<[f32; 4]>,
}

/// The GT database (OpenPCDet `gt_database`), built from the training samples.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct GtDatabase {
    /// All objects.
    pub objects: Vec<DbObject>,
}

impl GtDatabase {
    /// Collects every object of `samples` with its points (boundary included).
    #[must_use]
    pub fn build(samples: &[Sample]) -> Self {
        let mut objects = Vec::new();
        for s in samples {
            let inside = vfield_geom::points_in_boxes(&s.points, &s.boxes, 0.0);
            for (k, idx) in inside.into_iter().enumerate() {
                objects.push(DbObject {
                    frame: s.id.clone(),
                    class: s.classes[k],
                    box3: s.boxes[k],
                    points: idx.iter().map(|&i| s.points[i as usize]).collect(),
                });
            }
        }
        Self { objects }
    }
}

/// OpenPCDet's `DataBaseSampler`: tops each class up to its group's count with database objects (at their own
/// place, so their rays stay the sensor's), rejecting any that overlap a box in BEV, optionally sets each one down
/// on the scene's ground ([`vfield_geom::ground_plane`]), then removes the scene's points inside the sampled boxes and adds the
/// objects' points.
pub(crate) fn gt_sample(
    s: &mut Sample,
    db: &GtDatabase,
    groups: &[SampleGroup],
    class_names: &[String],
    align_to_ground: bool,
    rng: &mut SplitMix64,
) {
    let mut added: Vec<&DbObject> = Vec::new();
    for g in groups {
        let Some(class) = class_names.iter().position(|c| *c == g.class_name) else { continue };
        let have = s.classes.iter().filter(|c| **c == class).count();
        let want = g.count.saturating_sub(have);
        if want == 0 {
            continue;
        }
        let mut pool: Vec<&DbObject> = db
            .objects
            .iter()
            .filter(|o| o.class == class && o.points.len() >= g.min_points && o.frame != s.id)
            .collect();
        // Partial Fisher-Yates: the first `want` of a seeded permutation.
        let take = want.min(pool.len());
        for i in 0..take {
            let j = i + rng.below(pool.len() - i);
            pool.swap(i, j);
        }
        for cand in pool.into_iter().take(take) {
            let clash = s.boxes.iter().chain(added.iter().map(|o| &o.box3)).any(|b| {
                let d = (b.center.x - cand.box3.center.x).hypot(b.center.y - cand.box3.center.y);
                let r = 0.5 * (b.size.x.hypot(b.size.y) + cand.box3.size.x.hypot(cand.box3.size.y));
                d < r && vfield_geom::iou_bev(b, &cand.box3) > 0.0
            });
            if !clash {
                added.push(cand);
            }
        }
    }
    if added.is_empty() {
        return;
    }
    // The vertical shift of each sampled object: its box bottom onto the scene's ground plane under it.
    let plane = if align_to_ground { vfield_geom::ground_plane(&s.points, &s.boxes) } else { None };
    let shifts: Vec<f64> = added
        .iter()
        .map(|o| {
            let bottom = o.box3.center.z - 0.5 * o.box3.h();
            plane.map_or(0.0, |g| g.height_at(o.box3.center.x, o.box3.center.y) - bottom)
        })
        .collect();
    let boxes: Vec<Box3> = added
        .iter()
        .zip(&shifts)
        .map(|(o, dz)| {
            let mut b = o.box3;
            b.center.z += dz;
            b
        })
        .collect();
    let hit = vfield_geom::box_index_per_point(&s.points, &boxes, 0.0);
    let mut k = hit.iter();
    s.points.retain(|_| k.next().is_some_and(Option::is_none));
    for ((o, b), dz) in added.iter().zip(boxes).zip(&shifts) {
        let dz = *dz as f32;
        s.points.extend(o.points.iter().map(|p| [p[0], p[1], p[2] + dz, p[3]]));
        s.boxes.push(b);
        s.classes.push(o.class);
    }
}
