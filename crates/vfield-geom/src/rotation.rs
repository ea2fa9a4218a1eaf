//! Grouping objects into the G field bins: by relative rotation (the paper's choice, Sec. 3.2), or by distance or
//! point count (supp. Table 9). One field bank row per bin.

use nalgebra::Point3;

use crate::box3::{Box3, wrap_angle};

/// The relative orientation of an object seen from the sensor: its yaw minus the azimuth of the ray from
/// `origin` to its centre, wrapped to `[-pi, pi)`. Two cars that look the same to the sensor (same side facing
/// it) have the same relative rotation wherever they stand.
#[must_use]
pub fn relative_rotation(object: &Box3, origin: &Point3<f64>) -> f64 {
    let d = object.center - origin;
    wrap_angle(object.yaw - d.y.atan2(d.x))
}

/// What objects are grouped by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "kebab-case"))]
pub enum GroupBy {
    /// [`relative_rotation`], G equal bins over `[-pi, pi)`.
    RelativeRotation,
    /// Horizontal distance of the centre from the sensor, metres.
    Distance,
    /// Number of points inside the box.
    PointCount,
}

/// Bin edges: bin `i` holds values in `[edges[i], edges[i + 1])`; values below the first edge fall in bin 0 and
/// values at or above the last in the last bin, so every object gets a field.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Bins {
    /// What the value is.
    pub by: GroupBy,
    /// `G + 1` ascending edges.
    pub edges: Vec<f64>,
}

impl Bins {
    /// `g` equal relative-rotation bins over `[-pi, pi)` (`g = 0` is treated as 1).
    #[must_use]
    pub fn relative_rotation(g: usize) -> Self {
        Self::equal_width(GroupBy::RelativeRotation, -std::f64::consts::PI, std::f64::consts::PI, g)
    }

    /// `g` equal-width bins over `[lo, hi)`.
    #[must_use]
    pub fn equal_width(by: GroupBy, lo: f64, hi: f64, g: usize) -> Self {
        let g = g.max(1);
        let edges = (0..=g).map(|i| lo + (hi - lo) * i as f64 / g as f64).collect();
        Self { by, edges }
    }

    /// `g` bins holding about equally many of `values` (quantile edges), e.g. distances or point counts of the
    /// training objects. Non-finite values are ignored; with no finite value a single bin over everything.
    #[must_use]
    pub fn quantiles(by: GroupBy, values: &[f64], g: usize) -> Self {
        let g = g.max(1);
        let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return Self { by, edges: vec![f64::NEG_INFINITY, f64::INFINITY] };
        }
        v.sort_by(f64::total_cmp);
        let mut edges: Vec<f64> = (0..=g)
            .map(|i| {
                let pos = (i as f64 / g as f64) * (v.len() - 1) as f64;
                v[pos.round() as usize]
            })
            .collect();
        edges[0] = f64::NEG_INFINITY;
        edges[g] = f64::INFINITY;
        Self { by, edges }
    }

    /// Number of bins G.
    #[must_use]
    pub fn len(&self) -> usize {
        self.edges.len().saturating_sub(1).max(1)
    }

    /// Always false: there is at least one bin.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        false
    }

    /// The bin of a value.
    #[must_use]
    pub fn bin(&self, value: f64) -> usize {
        let g = self.len();
        if self.by == GroupBy::RelativeRotation && self.edges.len() == g + 1 {
            // Equal bins over the circle, possibly shifted (bin 0 starting at `lo`, not at -pi): the angle's offset
            // from `lo` modulo the span, so an angle below `lo` wraps into the last bin.
            let (lo, hi) = (self.edges[0], self.edges[g]);
            let span = hi - lo;
            let a = (wrap_angle(value) - lo).rem_euclid(span);
            let f = (a / span * g as f64).floor();
            return (f.max(0.0) as usize).min(g - 1);
        }
        // First edge strictly above the value, minus one.
        let above = self.edges[1..g].partition_point(|&e| e <= value);
        above.min(g - 1)
    }

    /// The value of `object` that this grouping looks at; `points_inside` is only used by
    /// [`GroupBy::PointCount`].
    #[must_use]
    pub fn value_of(&self, object: &Box3, origin: &Point3<f64>, points_inside: usize) -> f64 {
        match self.by {
            GroupBy::RelativeRotation => relative_rotation(object, origin),
            GroupBy::Distance => (object.center - origin).xy().norm(),
            GroupBy::PointCount => points_inside as f64,
        }
    }

    /// The bin of `object`.
    #[must_use]
    pub fn bin_of(&self, object: &Box3, origin: &Point3<f64>, points_inside: usize) -> usize {
        self.bin(self.value_of(object, origin, points_inside))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, PI};

    #[test]
    fn relative_rotation_is_pose_seen_from_sensor() {
        // A car ahead heading away and a car to the left heading left both show their rear: same value.
        let ahead = Box3::new([10.0, 0.0, 0.0], [4.0, 1.6, 1.5], 0.0);
        let left = Box3::new([0.0, 10.0, 0.0], [4.0, 1.6, 1.5], FRAC_PI_2);
        let o = Point3::origin();
        assert!(relative_rotation(&ahead, &o).abs() < 1e-12);
        assert!(relative_rotation(&left, &o).abs() < 1e-12);
        let facing = Box3::new([10.0, 0.0, 0.0], [4.0, 1.6, 1.5], PI);
        assert!((relative_rotation(&facing, &o).abs() - PI).abs() < 1e-12);
    }

    #[test]
    fn rotation_bins_cover_circle() {
        let b = Bins::relative_rotation(12);
        assert_eq!(b.len(), 12);
        assert_eq!(b.bin(-PI), 0);
        assert_eq!(b.bin(PI - 1e-12), 11);
        assert_eq!(b.bin(PI), 0); // wraps
        assert_eq!(b.bin(0.0), 6);
        assert_eq!(b.bin(7.0 * PI), 0);
    }

    /// Bins shifted by half a bin: the rear (0), side (pi / 2) and front (-pi) views fall in bin middles, and an
    /// angle below the first edge wraps into the last bin.
    #[test]
    fn shifted_rotation_bins_wrap() {
        let g = 12;
        let w = 2.0 * std::f64::consts::PI / g as f64;
        let b = Bins::equal_width(
            GroupBy::RelativeRotation,
            -std::f64::consts::PI + w / 2.0,
            std::f64::consts::PI + w / 2.0,
            g,
        );
        for view in [0.0, std::f64::consts::FRAC_PI_2, -std::f64::consts::FRAC_PI_2, -std::f64::consts::PI] {
            assert_eq!(b.bin(view - 0.45 * w), b.bin(view + 0.45 * w), "view {view}");
        }
        assert_eq!(b.bin(-std::f64::consts::PI), g - 1);
        assert_eq!(b.bin(-std::f64::consts::PI + 0.51 * w), 0);
        let mut seen = vec![0usize; g];
        for i in 0..1200 {
            seen[b.bin(-std::f64::consts::PI + (i as f64 + 0.5) * 2.0 * std::f64::consts::PI / 1200.0)] += 1;
        }
        assert!(seen.iter().all(|&n| n == 100), "{seen:?}");
    }

    #[test]
    fn quantile_bins_balance() {
        let v: Vec<f64> = (0..100).map(f64::from).collect();
        let b = Bins::quantiles(GroupBy::PointCount, &v, 4);
        let mut counts = [0; 4];
        for x in &v {
            counts[b.bin(*x)] += 1;
        }
        assert!(counts.iter().all(|&c| (20..=30).contains(&c)), "{counts:?}");
        assert_eq!(b.bin(-5.0), 0);
        assert_eq!(b.bin(1e9), 3);
    }
}
