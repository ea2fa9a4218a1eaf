//! Crash damage as a mesh deformation: vertices near the impact point are pushed along the impact direction
//! with a smooth falloff and a crumple noise, on the struck half of the car only.
//! Details: docs/SIM.md, "Module notes", `damage`.

use crate::noise;

/// Damage type (CrashD's classes).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum DamageKind {
    /// Frontal or rear impact.
    Linear,
    /// Side impact.
    TBone,
}

/// The struck face.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ImpactSide {
    /// +x.
    Front,
    /// -x.
    Rear,
    /// +y.
    Left,
    /// -y.
    Right,
}

impl ImpactSide {
    /// Outward normal of the face in the car frame.
    #[must_use]
    pub fn normal(self) -> [f64; 2] {
        match self {
            Self::Front => [1.0, 0.0],
            Self::Rear => [-1.0, 0.0],
            Self::Left => [0.0, 1.0],
            Self::Right => [0.0, -1.0],
        }
    }
}

/// Damage intensity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Severity {
    /// A dent.
    Light,
    /// A crumpled panel.
    Moderate,
    /// A crushed front / rear or side.
    Hard,
}

impl Severity {
    /// Peak intrusion depth for a normal car, metres (before the caps of [`Damage::apply`]).
    #[must_use]
    pub fn depth_m(self, kind: DamageKind) -> f64 {
        match (self, kind) {
            (Self::Light, DamageKind::Linear) => 0.55,
            (Self::Moderate, DamageKind::Linear) => 0.72,
            (Self::Hard, DamageKind::Linear) => 0.90,
            (Self::Light, DamageKind::TBone) => 0.27,
            (Self::Moderate, DamageKind::TBone) => 0.31,
            (Self::Hard, DamageKind::TBone) => 0.34,
        }
    }

    /// Falloff radius, metres.
    #[must_use]
    pub fn radius_m(self, kind: DamageKind) -> f64 {
        match (self, kind) {
            (Self::Light, DamageKind::Linear) => 1.00,
            (Self::Moderate, DamageKind::Linear) => 1.15,
            (Self::Hard, DamageKind::Linear) => 1.40,
            (Self::Light, DamageKind::TBone) => 1.10,
            (Self::Moderate, DamageKind::TBone) => 1.35,
            (Self::Hard, DamageKind::TBone) => 1.80,
        }
    }
}

/// One impact on one car.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Damage {
    /// Linear or t-bone.
    pub kind: DamageKind,
    /// Struck face (front / rear for linear, left / right for t-bone).
    pub side: ImpactSide,
    /// Intensity.
    pub severity: Severity,
    /// Impact centre along the face, in `[-1, 1]` of its usable half extent.
    pub offset: f64,
    /// Deviation of the impact direction from the face normal in the ground plane, radians.
    pub angle_rad: f64,
    /// Height of the impact centre above the ground, metres.
    pub height_m: f64,
    /// Whether the car is structurally weak (rare cars): 1.3 times the depth.
    pub weak: bool,
    /// Crumple-noise seed.
    pub seed: u64,
}

impl Damage {
    /// A random damage of `kind` and `severity`: side, impact point and angle drawn from `rng`.
    #[must_use]
    pub fn random(kind: DamageKind, severity: Severity, weak: bool, rng: &mut vfield_geom::rng::SplitMix64) -> Self {
        let side = match (kind, rng.next_f64() < 0.5) {
            (DamageKind::Linear, true) => ImpactSide::Front,
            (DamageKind::Linear, false) => ImpactSide::Rear,
            (DamageKind::TBone, true) => ImpactSide::Left,
            (DamageKind::TBone, false) => ImpactSide::Right,
        };
        Self {
            kind,
            side,
            severity,
            offset: rng.uniform(-1.0, 1.0),
            angle_rad: rng.uniform(-0.4, 0.4),
            height_m: rng.uniform(0.45, 0.7),
            weak,
            seed: rng.next_u64(),
        }
    }

    /// Direction the hitting car came from, as a unit vector in the car frame (the struck face's outward normal
    /// turned by `angle_rad`): the sensor must look along it (within 35 degrees) for the damage to be visible.
    #[must_use]
    pub fn hit_from(&self) -> [f64; 2] {
        let n = self.side.normal();
        let (s, c) = self.angle_rad.sin_cos();
        [c * n[0] - s * n[1], s * n[0] + c * n[1]]
    }

    /// Deforms `vertices` (car frame: x in `[-l/2, l/2]`, y in `[-w/2, w/2]`, z up from the ground) of a car
    /// of size `(l, w)`. Returns the number of vertices moved.
    pub fn apply(&self, vertices: &mut [[f32; 3]], length: f64, width: f64) -> usize {
        let scale = if self.weak { 1.3 } else { 1.0 };
        let along_extent = match self.side {
            ImpactSide::Front | ImpactSide::Rear => length,
            ImpactSide::Left | ImpactSide::Right => width,
        };
        // Capped so that nothing within 0.15 m of the centre plane moves (seat backs sit there).
        let crumple = (3.0 * self.severity.depth_m(self.kind) * scale + 0.3)
            .min(0.45 * along_extent)
            .min(0.5 * along_extent - 0.15);
        let depth = (self.severity.depth_m(self.kind) * scale).min(crumple / 2.2);
        let radius = self.severity.radius_m(self.kind) * scale.sqrt();
        let n = self.side.normal();
        // Impact centre on the face.
        let (face, centre_along) = match self.side {
            ImpactSide::Front | ImpactSide::Rear => (0.5 * length, self.offset * 0.25 * width),
            ImpactSide::Left | ImpactSide::Right => (0.5 * width, self.offset * 0.3 * length),
        };
        // Push direction: into the car, turned by the impact angle.
        let h = self.hit_from();
        let push = [-h[0], -h[1]];
        let tangent = [-n[1], n[0]];
        let mut moved = 0;
        for v in vertices.iter_mut() {
            let p = [f64::from(v[0]), f64::from(v[1]), f64::from(v[2])];
            let normal_coord = p[0] * n[0] + p[1] * n[1];
            let inward = face - normal_coord;
            if inward >= crumple || inward < -0.2 {
                continue;
            }
            let lateral = p[0] * tangent[0] + p[1] * tangent[1] - centre_along;
            let dz = p[2] - self.height_m;
            let rho = ((lateral / (1.2 * radius)).powi(2) + (dz / radius).powi(2)).sqrt();
            if rho >= 1.0 {
                continue;
            }
            let f = (1.0 - rho * rho).powi(2);
            let g = (1.0 - inward.max(0.0) / crumple).powi(2);
            let w = f * g;
            let q = [p[0] * 6.0, p[1] * 6.0, p[2] * 6.0];
            let n1 = noise::value3(self.seed, q[0], q[1], q[2]);
            let n2 = noise::value3(self.seed ^ 0xA5A5, q[0], q[1], q[2]);
            let n3 = noise::value3(self.seed ^ 0x5A5A, q[0], q[1], q[2]);
            // Never outwards along the push: a crash only removes material from the silhouette.
            let m = (depth * w * (1.0 + 0.3 * n1)).max(0.0);
            let across = 0.15 * depth * w;
            let d = [push[0] * m + tangent[0] * across * n2, push[1] * m + tangent[1] * across * n2, across * n3];
            if m > 0.0 {
                moved += 1;
            }
            *v = [(p[0] + d[0]) as f32, (p[1] + d[1]) as f32, ((p[2] + d[2]).max(0.02)) as f32];
        }
        moved
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::car::{CarModel, CarShape, build};
    use vfield_geom::rng::SplitMix64;

    #[test]
    fn damage_stays_on_the_struck_half_and_deepens_with_severity() {
        let mut rng = SplitMix64::new(4);
        let shape = CarShape::random(CarModel::Sedan, &mut rng);
        let clean = build(&shape, 1).body;
        let mut last_depth = 0.0;
        for severity in [Severity::Light, Severity::Moderate, Severity::Hard] {
            for side in [ImpactSide::Front, ImpactSide::Rear, ImpactSide::Left, ImpactSide::Right] {
                let kind = if matches!(side, ImpactSide::Front | ImpactSide::Rear) {
                    DamageKind::Linear
                } else {
                    DamageKind::TBone
                };
                let d =
                    Damage { kind, side, severity, offset: 0.2, angle_rad: 0.2, height_m: 0.55, weak: false, seed: 9 };
                let mut v = clean.vertices.clone();
                let moved = d.apply(&mut v, shape.length, shape.width);
                assert!(moved > 10, "{severity:?} {side:?} moved {moved}");
                let n = side.normal();
                let mut max_push: f64 = 0.0;
                for (a, b) in clean.vertices.iter().zip(&v) {
                    if a == b {
                        continue;
                    }
                    let along = f64::from(a[0]) * n[0] + f64::from(a[1]) * n[1];
                    assert!(along > 0.0, "{side:?}: a vertex on the far half moved");
                    let push = -(f64::from(b[0] - a[0]) * n[0] + f64::from(b[1] - a[1]) * n[1]);
                    max_push = max_push.max(push);
                }
                if side == ImpactSide::Front {
                    assert!(max_push > last_depth, "{severity:?}: {max_push} <= {last_depth}");
                    last_depth = max_push;
                }
            }
        }
        assert!(last_depth > 0.3, "hard front damage only {last_depth} m deep");
    }

    #[test]
    fn hit_direction_turns_with_the_angle() {
        let d = Damage {
            kind: DamageKind::TBone,
            side: ImpactSide::Left,
            severity: Severity::Hard,
            offset: 0.0,
            angle_rad: 0.0,
            height_m: 0.6,
            weak: true,
            seed: 0,
        };
        assert_eq!(d.hit_from(), [0.0, 1.0]);
        let e = Damage { angle_rad: 0.3, ..d };
        let h = e.hit_from();
        assert!((h[0] * h[0] + h[1] * h[1] - 1.0).abs() < 1e-12);
        assert!(h[0] < 0.0);
    }
}
