//! The ground: an analytic height field (a gently tilted plane plus smooth bumps and fine roughness) with road
//! markings, intersected exactly by Newton steps instead of being tessellated into the BVH.

use crate::mesh::{Material, Surface};
use crate::noise;

/// How the ground is painted.
#[derive(Debug, Clone, PartialEq)]
pub enum GroundStyle {
    /// A street along `dir_rad` through the point `origin_xy`: asphalt for `|lateral| <= half_width_m`, lane
    /// lines every `lane_width_m` (dashed inside, solid at the edges), beyond that unpaved ground.
    Street {
        /// Heading of the road, radians.
        dir_rad: f64,
        /// A point on the road's centre line.
        origin_xy: [f64; 2],
        /// Half the paved width, metres.
        half_width_m: f64,
        /// Lane width, metres.
        lane_width_m: f64,
        /// Albedo of the asphalt.
        asphalt_albedo: f32,
        /// Albedo beyond the road (dirt, grass, gravel).
        verge_albedo: f32,
        /// A cross street, if the scene has a junction: asphalt for `|along - along_m| <= half_width_m` at any
        /// lateral offset, without lane lines.
        cross: Option<CrossStreet>,
    },
    /// A parking lot: asphalt everywhere with a grid of bay lines.
    Lot {
        /// Albedo of the asphalt.
        asphalt_albedo: f32,
        /// Bay width, metres.
        bay_m: f64,
    },
}

/// A street crossing the main one at right angles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CrossStreet {
    /// Position of its centre line along the main street, metres from the main street's origin.
    pub along_m: f64,
    /// Half its paved width, metres.
    pub half_width_m: f64,
}

impl CrossStreet {
    /// Whether the stretch `[u0, u1]` along the main street meets the cross street widened by `margin_m`.
    #[must_use]
    pub fn meets(&self, u0: f64, u1: f64, margin_m: f64) -> bool {
        u1 > self.along_m - self.half_width_m - margin_m && u0 < self.along_m + self.half_width_m + margin_m
    }
}

/// The ground height field `z(x, y)` in the LiDAR frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Ground {
    /// Height at the sensor's foot point `(0, 0)` (`-mount_height_m`).
    pub z0_m: f64,
    /// Slope `(dz/dx, dz/dy)`.
    pub slope: [f64; 2],
    /// Amplitude of the long undulations, metres.
    pub bump_m: f64,
    /// Their wavelength, metres.
    pub bump_wavelength_m: f64,
    /// Amplitude of the fine roughness, metres.
    pub rough_m: f64,
    /// Noise seed.
    pub seed: u64,
    /// Surface paint.
    pub style: GroundStyle,
}

impl Ground {
    /// A flat ground at `z0_m`, no bumps.
    #[must_use]
    pub fn flat(z0_m: f64, style: GroundStyle) -> Self {
        Self { z0_m, slope: [0.0; 2], bump_m: 0.0, bump_wavelength_m: 5.0, rough_m: 0.0, seed: 0, style }
    }

    fn relief(&self, x: f64, y: f64) -> (f64, [f64; 2]) {
        let mut z = 0.0;
        let mut g = [0.0; 2];
        if self.bump_m > 0.0 {
            let f = 1.0 / self.bump_wavelength_m.max(0.1);
            let (v, d) = noise::value2_grad(self.seed, x * f, y * f);
            z += self.bump_m * v;
            g[0] += self.bump_m * d[0] * f;
            g[1] += self.bump_m * d[1] * f;
        }
        if self.rough_m > 0.0 {
            let f = 1.0 / 0.6;
            let (v, d) = noise::value2_grad(self.seed ^ 0x5bd1_e995, x * f, y * f);
            z += self.rough_m * v;
            g[0] += self.rough_m * d[0] * f;
            g[1] += self.rough_m * d[1] * f;
        }
        (z, g)
    }

    /// Height and gradient at `(x, y)`.
    #[must_use]
    pub fn height(&self, x: f64, y: f64) -> (f64, [f64; 2]) {
        self.height_rebased(x, y, self.relief(0.0, 0.0).0)
    }

    fn height_rebased(&self, x: f64, y: f64, r0: f64) -> (f64, [f64; 2]) {
        let (r, g) = self.relief(x, y);
        (self.z0_m + self.slope[0] * x + self.slope[1] * y + r - r0, [self.slope[0] + g[0], self.slope[1] + g[1]])
    }

    /// The first intersection of `o + t d` (t > 0) with the ground, below `t_max`.
    #[must_use]
    pub fn intersect(&self, o: [f64; 3], d: [f64; 3], t_max: f64) -> Option<f64> {
        self.intersect_with_normal(o, d, t_max).map(|(t, _)| t)
    }

    /// [`Self::intersect`] plus the unit surface normal at the hit.
    #[must_use]
    pub fn intersect_with_normal(&self, o: [f64; 3], d: [f64; 3], t_max: f64) -> Option<(f64, [f64; 3])> {
        // Start on the mean plane, then refine on the full height field.
        let denom = d[2] - self.slope[0] * d[0] - self.slope[1] * d[1];
        if denom >= -1e-9 {
            return None;
        }
        let num = self.z0_m + self.slope[0] * o[0] + self.slope[1] * o[1] - o[2];
        let mut t = num / denom;
        if t.is_nan() || t <= 0.0 {
            return None;
        }
        // The relief only moves the hit by centimetres: give up early on rays that end far beyond t_max.
        if t > 1.5 * t_max + 10.0 {
            return None;
        }
        let r0 = self.relief(0.0, 0.0).0;
        let f = |t: f64| {
            let (z, g) = self.height_rebased(o[0] + t * d[0], o[1] + t * d[1], r0);
            (o[2] + t * d[2] - z, d[2] - g[0] * d[0] - g[1] * d[1], g)
        };
        let mut grad = self.slope;
        let mut converged = false;
        for _ in 0..6 {
            let (v, dv, g) = f(t);
            grad = g;
            if v.abs() < 1e-5 {
                converged = true;
                break;
            }
            if dv.abs() < 1e-9 {
                break;
            }
            t -= v / dv;
        }
        if !converged || t.is_nan() || t <= 0.0 {
            // Grazing rays: bisect between the crossings of the planes bounding the relief.
            // The relief is re-based to 0 under the sensor, so it spans twice its amplitude.
            let amp = 2.0 * (self.bump_m + self.rough_m) + 1e-6;
            let mut a = ((num + amp) / denom).max(0.0);
            let mut b = (num - amp) / denom;
            if b.is_nan() || b <= 0.0 {
                return None;
            }
            for _ in 0..26 {
                let m = 0.5 * (a + b);
                if f(m).0 > 0.0 {
                    a = m;
                } else {
                    b = m;
                }
            }
            t = 0.5 * (a + b);
            grad = f(t).2;
        }
        if !(t > 0.0 && t < t_max) {
            return None;
        }
        let n = [-grad[0], -grad[1], 1.0];
        let l = (n[0] * n[0] + n[1] * n[1] + 1.0).sqrt();
        Some((t, [n[0] / l, n[1] / l, n[2] / l]))
    }

    /// Unit normal at `(x, y)`.
    #[must_use]
    pub fn normal(&self, x: f64, y: f64) -> [f64; 3] {
        let (_, g) = self.height(x, y);
        let n = [-g[0], -g[1], 1.0];
        let l = (n[0] * n[0] + n[1] * n[1] + 1.0).sqrt();
        [n[0] / l, n[1] / l, n[2] / l]
    }

    /// The surface at `(x, y)`: asphalt, lane paint, verge.
    #[must_use]
    pub fn surface(&self, x: f64, y: f64) -> Surface {
        match &self.style {
            GroundStyle::Street {
                dir_rad,
                origin_xy,
                half_width_m,
                lane_width_m,
                asphalt_albedo,
                verge_albedo,
                cross,
            } => {
                let (s, c) = dir_rad.sin_cos();
                let (dx, dy) = (x - origin_xy[0], y - origin_xy[1]);
                let along = c * dx + s * dy;
                let lateral = -s * dx + c * dy;
                if lateral.abs() > *half_width_m {
                    if cross.is_some_and(|x| (along - x.along_m).abs() <= x.half_width_m) {
                        return Surface::new(Material::Asphalt, *asphalt_albedo);
                    }
                    // Unpaved: patchy albedo.
                    let n = noise::value3(self.seed ^ 0x77, x * 0.5, y * 0.5, 0.0) as f32;
                    return Surface::new(Material::Concrete, (verge_albedo + 0.08 * n).clamp(0.05, 0.9));
                }
                let line_half = 0.075;
                let edge = (half_width_m - lateral.abs()).abs() < line_half + 0.05 && lateral.abs() < *half_width_m;
                let k = ((lateral + half_width_m) / lane_width_m.max(0.5)).round();
                let lane_line = (lateral + half_width_m - k * lane_width_m).abs() < line_half
                    && k > 0.0
                    && k * lane_width_m < 2.0 * half_width_m - 0.5;
                let dashed = along.rem_euclid(12.0) < 4.0;
                if edge || (lane_line && dashed) {
                    Surface::new(Material::Paint, 0.75)
                } else {
                    Surface::new(Material::Asphalt, *asphalt_albedo)
                }
            }
            GroundStyle::Lot { asphalt_albedo, bay_m } => {
                let along = y.rem_euclid(bay_m.max(1.0));
                let row = x.rem_euclid(16.0);
                if along < 0.12 && row < 5.0 {
                    Surface::new(Material::Paint, 0.7)
                } else {
                    Surface::new(Material::Asphalt, *asphalt_albedo)
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bumpy() -> Ground {
        Ground {
            z0_m: -1.73,
            slope: [0.01, -0.02],
            bump_m: 0.05,
            bump_wavelength_m: 4.0,
            rough_m: 0.01,
            seed: 3,
            style: GroundStyle::Lot { asphalt_albedo: 0.2, bay_m: 2.6 },
        }
    }

    #[test]
    fn ground_is_at_mount_height_under_the_sensor() {
        let g = bumpy();
        assert!((g.height(0.0, 0.0).0 + 1.73).abs() < 1e-12);
    }

    #[test]
    fn intersection_lies_on_the_height_field() {
        let g = bumpy();
        for k in 0..200 {
            let az = f64::from(k) * 0.0314;
            let el = (-2.0 - f64::from(k % 20)).to_radians();
            let d = [el.cos() * az.cos(), el.cos() * az.sin(), el.sin()];
            let Some(t) = g.intersect([0.0; 3], d, 200.0) else { continue };
            let p = [t * d[0], t * d[1], t * d[2]];
            let (z, _) = g.height(p[0], p[1]);
            assert!((p[2] - z).abs() < 2e-5, "off the surface by {}", p[2] - z);
        }
        // Rays going up never hit.
        assert!(g.intersect([0.0; 3], [1.0, 0.0, 0.1], 200.0).is_none());
    }

    #[test]
    fn flat_ground_matches_the_plane_formula() {
        let g = Ground::flat(-1.73, GroundStyle::Lot { asphalt_albedo: 0.2, bay_m: 2.6 });
        let el = (-10.0f64).to_radians();
        let t = g.intersect([0.0; 3], [el.cos(), 0.0, el.sin()], 200.0).unwrap();
        assert!((t - 1.73 / el.sin().abs()).abs() < 1e-9);
    }
}
