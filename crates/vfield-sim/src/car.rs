//! Procedural cars: sixteen body styles (five *normal*, five *rare*, six of US roads) as parametric lofts with
//! wheels, cabin, see-through windows and a visible interior, in a local frame (x forward, y left, z up, ground at
//! z = 0), and the vehicle mixes of the street domains. Details: docs/SIM.md, "Module notes", `car`, and
//! "Waymo-like".

use crate::mesh::{Material, Mesh, Surface};
use crate::noise;
use vfield_geom::rng::SplitMix64;

/// The body styles.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum CarModel {
    /// Three-box saloon.
    Sedan,
    /// Two-box with a steep tailgate.
    Hatchback,
    /// Estate: roof to the rear.
    Wagon,
    /// Tall, high ground clearance.
    Suv,
    /// Small hatchback.
    Compact,
    /// Rare: a tiny two-seater city car.
    CityCar,
    /// Rare: a low wedge-shaped sports car.
    WedgeSports,
    /// Rare: a long-hood muscle car.
    Muscle,
    /// Rare: an old car with upright, flat panels.
    BoxyOld,
    /// Rare: a tall one-box microvan.
    Microvan,
    /// US: a mid-size saloon of US roads (Camry, Accord, Altima, Malibu class).
    FullSizeSedan,
    /// US: a compact crossover (RAV4, CR-V, Rogue, Equinox class).
    Crossover,
    /// US: a mid- or full-size SUV (Explorer, Highlander, Tahoe, Suburban class).
    LargeSuv,
    /// US: a crew-cab pickup (F-150, Silverado, Ram 1500, Tacoma class); the bed is closed, as under a cover.
    Pickup,
    /// US: a minivan (Pacifica, Odyssey, Sienna class).
    Minivan,
    /// US: a full-size van (Transit, Sprinter, ProMaster class).
    FullSizeVan,
}

impl CarModel {
    /// The *normal* styles (what KITTI and Waymo streets are full of).
    pub const NORMAL: [CarModel; 5] = [Self::Sedan, Self::Hatchback, Self::Wagon, Self::Suv, Self::Compact];
    /// The *rare* styles (CrashD's `unusual`).
    pub const RARE: [CarModel; 5] = [Self::CityCar, Self::WedgeSports, Self::Muscle, Self::BoxyOld, Self::Microvan];
    /// The styles of US roads that KITTI's streets lack (the Waymo-like domain's mix adds them).
    pub const US: [CarModel; 6] =
        [Self::FullSizeSedan, Self::Crossover, Self::LargeSuv, Self::Pickup, Self::Minivan, Self::FullSizeVan];

    /// How a CrashD-like lot of rare cars draws its styles: weights out of [`Self::CRASHD_RARE_TOTAL`]. CrashD's
    /// rare cars "resemble old cars from various regions, and also include a wedge-shaped sports car" (the paper's
    /// supplementary), so the two old saloons take most draws and the three styles whose size is far from every
    /// KITTI car (the tiny city car, the wedge, the microvan) the rest. The share of those three is the one number
    /// calibrated (docs/EVALUATION.md, "The rare shapes' gap calibrated"): a standard-recipe detector that no table
    /// reports finds them at IoU 0.7 almost never, the old saloons mostly, and the paper's PointPillars scores rare
    /// clean cars at 52 % of normal clean ones. The KITTI-like and Waymo-like streets draw [`Self::RARE`] evenly.
    pub const CRASHD_RARE_MIX: [(CarModel, usize); 5] =
        [(Self::BoxyOld, 17), (Self::Muscle, 17), (Self::CityCar, 2), (Self::WedgeSports, 2), (Self::Microvan, 2)];
    /// The sum of [`Self::CRASHD_RARE_MIX`]'s weights.
    pub const CRASHD_RARE_TOTAL: usize = {
        let mut total = 0;
        let mut i = 0;
        while i < Self::CRASHD_RARE_MIX.len() {
            total += Self::CRASHD_RARE_MIX[i].1;
            i += 1;
        }
        total
    };

    /// The rare style of a CrashD-like draw `draw` in `0..CRASHD_RARE_TOTAL` ([`Self::CRASHD_RARE_MIX`]); a larger
    /// draw gives the last style.
    #[must_use]
    pub fn crashd_rare(draw: usize) -> CarModel {
        let mut left = draw;
        for (model, weight) in Self::CRASHD_RARE_MIX {
            if left < weight {
                return model;
            }
            left -= weight;
        }
        Self::CRASHD_RARE_MIX[Self::CRASHD_RARE_MIX.len() - 1].0
    }

    /// Whether this style is *rare*.
    #[must_use]
    pub fn is_rare(self) -> bool {
        Self::RARE.contains(&self)
    }

    /// Lower-case name.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Sedan => "sedan",
            Self::Hatchback => "hatchback",
            Self::Wagon => "wagon",
            Self::Suv => "suv",
            Self::Compact => "compact",
            Self::CityCar => "city-car",
            Self::WedgeSports => "wedge-sports",
            Self::Muscle => "muscle",
            Self::BoxyOld => "boxy-old",
            Self::Microvan => "microvan",
            Self::FullSizeSedan => "full-size-sedan",
            Self::Crossover => "crossover",
            Self::LargeSuv => "large-suv",
            Self::Pickup => "pickup",
            Self::Minivan => "minivan",
            Self::FullSizeVan => "full-size-van",
        }
    }
}

/// The parameters of one car body. Heights are above the ground, `s_*` are distances from the front end.
#[derive(Debug, Clone, PartialEq)]
pub struct CarShape {
    /// Style it was drawn from.
    pub model: CarModel,
    /// Length, metres.
    pub length: f64,
    /// Body width without mirrors.
    pub width: f64,
    /// Roof height.
    pub height: f64,
    /// Lowest point of the body between the axles.
    pub clearance: f64,
    /// Tyre radius.
    pub wheel_radius: f64,
    /// Tyre width.
    pub wheel_width: f64,
    /// Front axle's distance from the front end.
    pub s_front_axle: f64,
    /// Rear axle's distance from the front end.
    pub s_rear_axle: f64,
    /// Top of the front face (bumper and grille).
    pub nose_height: f64,
    /// Hood height at the windshield base.
    pub hood_height: f64,
    /// Height of the beltline (window sills).
    pub belt_height: f64,
    /// Height of the rear deck (trunk lid or tailgate top) at the rear window base.
    pub deck_height: f64,
    /// Top of the rear face.
    pub tail_height: f64,
    /// Windshield base.
    pub s_windshield: f64,
    /// Windshield top (start of the flat roof).
    pub s_roof_front: f64,
    /// End of the flat roof.
    pub s_roof_rear: f64,
    /// Rear window base (end of the greenhouse).
    pub s_rear_window: f64,
    /// How much narrower the roof is than the body, per side (tumblehome).
    pub roof_inset: f64,
    /// Plan-view corner radius.
    pub corner_radius: f64,
    /// Crown of hood and roof across the width.
    pub crown: f64,
    /// Paint.
    pub paint: Surface,
}

fn paint(rng: &mut SplitMix64) -> Surface {
    // Reflectance of common car colours at 905 nm: black, grey/silver, white, red, blue, green/other.
    let u = rng.next_f64();
    let a = if u < 0.2 {
        rng.uniform(0.04, 0.1)
    } else if u < 0.5 {
        rng.uniform(0.3, 0.5)
    } else if u < 0.75 {
        rng.uniform(0.6, 0.8)
    } else if u < 0.86 {
        rng.uniform(0.35, 0.5)
    } else if u < 0.95 {
        rng.uniform(0.15, 0.28)
    } else {
        rng.uniform(0.2, 0.4)
    };
    Surface::new(Material::Paint, a as f32)
}

impl CarShape {
    /// Draws a car of `model`: dimensions from the style's real range, every proportion jittered by a few
    /// per cent.
    #[must_use]
    pub fn random(model: CarModel, rng: &mut SplitMix64) -> Self {
        // (l lo, l hi, w lo, w hi, h lo, h hi, clearance, wheel r, front axle/L, wheelbase/L,
        //  nose, hood, belt, deck, tail, ws/L, roof front/L, roof rear/L, rear window/L, inset, corner, crown)
        #[rustfmt::skip]
        let p: [f64; 22] = match model {
            CarModel::Sedan =>       [4.45, 4.95, 1.76, 1.86, 1.40, 1.50, 0.14, 0.32, 0.19, 0.59, 0.70, 0.95, 0.98, 1.02, 0.98, 0.29, 0.44, 0.70, 0.83, 0.14, 0.45, 0.03],
            CarModel::Hatchback =>   [3.95, 4.40, 1.72, 1.80, 1.42, 1.52, 0.14, 0.31, 0.19, 0.62, 0.68, 0.93, 0.97, 1.00, 0.95, 0.27, 0.43, 0.80, 0.97, 0.13, 0.45, 0.03],
            CarModel::Wagon =>       [4.55, 4.95, 1.78, 1.86, 1.46, 1.54, 0.14, 0.32, 0.18, 0.60, 0.70, 0.95, 0.99, 1.00, 0.96, 0.28, 0.42, 0.90, 0.985, 0.12, 0.45, 0.03],
            CarModel::Suv =>         [4.40, 4.85, 1.82, 1.95, 1.62, 1.78, 0.21, 0.37, 0.19, 0.60, 0.85, 1.08, 1.12, 1.12, 1.08, 0.27, 0.38, 0.88, 0.98, 0.12, 0.40, 0.02],
            CarModel::Compact =>     [3.65, 4.05, 1.66, 1.76, 1.44, 1.54, 0.14, 0.30, 0.18, 0.63, 0.66, 0.91, 0.96, 0.98, 0.94, 0.25, 0.42, 0.80, 0.97, 0.12, 0.45, 0.03],
            CarModel::CityCar =>     [2.55, 2.85, 1.50, 1.62, 1.52, 1.60, 0.14, 0.28, 0.15, 0.70, 0.62, 0.85, 0.90, 0.92, 0.90, 0.13, 0.36, 0.94, 0.995, 0.08, 0.40, 0.03],
            CarModel::WedgeSports => [4.15, 4.50, 1.88, 1.98, 1.05, 1.16, 0.11, 0.33, 0.21, 0.58, 0.42, 0.78, 0.82, 0.90, 0.88, 0.40, 0.58, 0.72, 0.92, 0.20, 0.25, 0.02],
            CarModel::Muscle =>      [4.80, 5.20, 1.85, 1.95, 1.28, 1.38, 0.13, 0.34, 0.17, 0.59, 0.78, 0.92, 0.95, 0.96, 0.93, 0.40, 0.54, 0.72, 0.92, 0.14, 0.25, 0.02],
            CarModel::BoxyOld =>     [4.30, 4.80, 1.64, 1.76, 1.42, 1.55, 0.16, 0.31, 0.18, 0.58, 0.80, 0.88, 0.92, 0.95, 0.92, 0.30, 0.36, 0.66, 0.72, 0.06, 0.12, 0.005],
            CarModel::Microvan =>    [3.35, 3.90, 1.45, 1.62, 1.72, 1.92, 0.15, 0.28, 0.15, 0.68, 0.75, 0.95, 1.00, 1.00, 0.98, 0.06, 0.20, 0.97, 0.995, 0.06, 0.20, 0.02],
            // US styles: length, width (body, no mirrors) and height ranges span the class's best sellers'
            // published dimensions (docs/SIM.md, "Waymo-like"); proportions as the nearest European style.
            CarModel::FullSizeSedan => [4.80, 5.00, 1.82, 1.87, 1.42, 1.48, 0.14, 0.33, 0.19, 0.58, 0.70, 0.95, 0.98, 1.02, 0.98, 0.29, 0.44, 0.70, 0.83, 0.14, 0.45, 0.03],
            CarModel::Crossover =>   [4.55, 4.70, 1.83, 1.89, 1.65, 1.72, 0.20, 0.36, 0.19, 0.60, 0.82, 1.05, 1.10, 1.10, 1.05, 0.27, 0.38, 0.88, 0.98, 0.12, 0.40, 0.02],
            CarModel::LargeSuv =>    [4.90, 5.75, 1.93, 2.06, 1.73, 1.94, 0.22, 0.40, 0.17, 0.58, 0.92, 1.18, 1.22, 1.22, 1.18, 0.25, 0.36, 0.90, 0.985, 0.11, 0.35, 0.02],
            CarModel::Pickup =>      [5.35, 5.95, 1.89, 2.08, 1.78, 1.98, 0.24, 0.40, 0.16, 0.62, 1.00, 1.22, 1.28, 1.28, 1.22, 0.24, 0.36, 0.46, 0.50, 0.10, 0.25, 0.02],
            CarModel::Minivan =>     [5.10, 5.22, 1.97, 2.02, 1.72, 1.80, 0.15, 0.35, 0.17, 0.59, 0.75, 1.02, 1.05, 1.05, 1.02, 0.14, 0.30, 0.95, 0.99, 0.10, 0.35, 0.02],
            CarModel::FullSizeVan => [5.45, 6.00, 2.00, 2.10, 2.05, 2.55, 0.18, 0.38, 0.15, 0.62, 0.85, 1.15, 1.20, 1.20, 1.15, 0.14, 0.27, 0.97, 0.995, 0.08, 0.25, 0.02],
        };
        let j = |rng: &mut SplitMix64, v: f64| v * rng.uniform(0.97, 1.03);
        let length = rng.uniform(p[0], p[1]);
        let width = rng.uniform(p[2], p[3]);
        let height = rng.uniform(p[4], p[5]);
        let s_front_axle = j(rng, p[8]) * length;
        let s_rear_axle = s_front_axle + j(rng, p[9]) * length;
        let nose_height = j(rng, p[10]);
        let hood_height = j(rng, p[11]).max(nose_height);
        let belt_height = j(rng, p[12]).max(hood_height).min(height - 0.3);
        let deck_height = j(rng, p[13]).min(height - 0.25);
        let tail_height = j(rng, p[14]).min(deck_height);
        let s_windshield = j(rng, p[15]) * length;
        let s_roof_front = (j(rng, p[16]) * length).max(s_windshield + 0.1);
        let s_roof_rear = (j(rng, p[17]) * length).max(s_roof_front + 0.3).min(length - 0.1);
        let s_rear_window = (p[18] * length).min(length - 0.02).max(s_roof_rear + 0.05);
        Self {
            model,
            length,
            width,
            height,
            clearance: j(rng, p[6]),
            wheel_radius: j(rng, p[7]),
            wheel_width: rng.uniform(0.18, 0.25),
            s_front_axle,
            s_rear_axle: s_rear_axle.min(length - 0.45),
            nose_height,
            hood_height,
            belt_height,
            deck_height,
            tail_height,
            s_windshield,
            s_roof_front,
            s_roof_rear,
            s_rear_window,
            roof_inset: j(rng, p[19]),
            corner_radius: j(rng, p[20]).min(0.45 * width),
            crown: p[21],
            paint: paint(rng),
        }
    }

    /// Top of the body (hood, roof or deck) at distance `s` from the front.
    fn top(&self, s: f64) -> f64 {
        let nose_len = (0.25 * self.s_windshield).clamp(0.05, 0.3);
        let keys = [
            (0.0, self.nose_height),
            (nose_len, self.nose_height + 0.6 * (self.hood_height - self.nose_height)),
            (self.s_windshield, self.hood_height),
            (self.s_roof_front, self.height),
            (self.s_roof_rear, self.height),
            (self.s_rear_window, self.deck_height),
            (self.length, self.tail_height),
        ];
        let z = piecewise(&keys, s);
        // A slight rise of the roof between its ends.
        if s > self.s_roof_front && s < self.s_roof_rear {
            let u = (s - self.s_roof_front) / (self.s_roof_rear - self.s_roof_front);
            z + 0.02 * (std::f64::consts::PI * u).sin() - 0.02
        } else {
            z
        }
    }

    /// Beltline height at `s` (equal to the top outside the greenhouse).
    fn belt(&self, s: f64) -> f64 {
        if s <= self.s_windshield || s >= self.s_rear_window {
            return self.top(s);
        }
        let u = (s - self.s_windshield) / (self.s_rear_window - self.s_windshield);
        let b = self.hood_height + u * (self.deck_height - self.hood_height);
        b.max(self.belt_height.min(self.top(s))).min(self.top(s))
    }

    /// Lowest body point at `s`: clearance, raised overhangs, wheel arches.
    fn bottom(&self, s: f64) -> f64 {
        let mut z = self.clearance;
        let front = self.s_front_axle - self.wheel_radius;
        if s < front {
            z += 0.12 * (1.0 - s / front.max(0.1));
        }
        let rear = self.s_rear_axle + self.wheel_radius;
        if s > rear {
            z += 0.15 * (s - rear) / (self.length - rear).max(0.1);
        }
        let arch = self.wheel_radius + 0.05;
        for axle in [self.s_front_axle, self.s_rear_axle] {
            let d = s - axle;
            if d.abs() < arch {
                z = z.max(self.wheel_radius + (arch * arch - d * d).sqrt());
            }
        }
        z.min(self.belt(s) - 0.1)
    }

    /// Half width of the body at `s` (rounded corners in plan view).
    fn half_width(&self, s: f64) -> f64 {
        let r = self.corner_radius;
        let w = 0.5 * self.width;
        let d = if s < r {
            r - s
        } else if s > self.length - r {
            s - (self.length - r)
        } else {
            return w;
        };
        let u = (d / r).min(1.0);
        // Elliptic rounding, never narrower than 55 % at the very end.
        w - r + r * (1.0 - u * u).max(0.0).sqrt().max(0.35)
    }
}

/// Which body styles a street's *normal* cars are drawn from (the rare ones come from [`CarModel::RARE`] in
/// every domain, at the street's `rare_share`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum VehicleMix {
    /// KITTI-like: the five [`CarModel::NORMAL`] styles, equally likely (European sizes: their mean is close
    /// to the sales-weighted mean of German registrations, 4.40 x 1.79 x 1.49 m, in Wang et al.'s code).
    Kitti,
    /// Waymo-like: the US mix of [`VehicleMix::US_SHARES`], aimed at the sales-weighted mean of US light
    /// vehicles (5.15 x 1.93 x 1.75 m, same source): more crossovers, SUVs, pickups and vans.
    Us,
}

impl VehicleMix {
    /// The shares of the US mix (they add up to 1).
    pub const US_SHARES: [(CarModel, f64); 7] = [
        (CarModel::Sedan, 0.06),
        (CarModel::FullSizeSedan, 0.16),
        (CarModel::Crossover, 0.26),
        (CarModel::LargeSuv, 0.20),
        (CarModel::Pickup, 0.18),
        (CarModel::Minivan, 0.09),
        (CarModel::FullSizeVan, 0.05),
    ];

    /// Draws a normal car's style. The KITTI mix makes exactly the draw the street generator always made
    /// (`NORMAL[rng.below(5)]`), so KITTI-like scenes stay bit-identical.
    pub fn draw(self, rng: &mut SplitMix64) -> CarModel {
        match self {
            Self::Kitti => CarModel::NORMAL[rng.below(CarModel::NORMAL.len())],
            Self::Us => {
                let u = rng.next_f64();
                let mut acc = 0.0;
                for (model, share) in Self::US_SHARES {
                    acc += share;
                    if u < acc {
                        return model;
                    }
                }
                Self::US_SHARES[Self::US_SHARES.len() - 1].0
            }
        }
    }
}

fn piecewise(keys: &[(f64, f64)], s: f64) -> f64 {
    let Some(first) = keys.first() else { return 0.0 };
    if s <= first.0 {
        return first.1;
    }
    for w in keys.windows(2) {
        let ((s0, z0), (s1, z1)) = (w[0], w[1]);
        if s <= s1 {
            let u = if s1 > s0 { (s - s0) / (s1 - s0) } else { 1.0 };
            return z0 + u * (z1 - z0);
        }
    }
    keys[keys.len() - 1].1
}

/// Which part of the car a triangle belongs to: the damage model moves `Body` and `Interior` vertices only.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CarMesh {
    /// Panels, glass, mirrors and interior: deformable.
    pub body: Mesh,
    /// Wheels: rigid.
    pub wheels: Mesh,
}

impl CarMesh {
    /// Body and wheels as one mesh.
    #[must_use]
    pub fn merged(&self) -> Mesh {
        let mut m = self.body.clone();
        m.append(&self.wheels);
        m
    }
}

// Ring layout (index ranges), for material assignment: see `ring`.
const SIDE: usize = 5; // lower side, per side
const GREEN: usize = 4; // greenhouse side, per side
const TOP: usize = 7; // across the top
const BOTTOM: usize = 3; // across the bottom

/// Builds the mesh of `shape` in the car's local frame: x in `[-l/2, l/2]` (front at +l/2), y in
/// `[-w/2, w/2]`, z in `[0, h]`.
#[must_use]
pub fn build(shape: &CarShape, seed: u64) -> CarMesh {
    let l = shape.length;
    let x_of = |s: f64| 0.5 * l - s;
    // Stations: dense where the shape bends, always including the key points.
    let mut st: Vec<f64> = Vec::new();
    let mut s = 0.0;
    while s < l {
        st.push(s);
        let near_end = s < shape.corner_radius || s > l - shape.corner_radius;
        s += if near_end { 0.05 } else { 0.09 };
    }
    st.push(l);
    // A ring at x = 0 and ring vertices at y = 0 keep every triangle on one side of the symmetry planes, so a
    // damage that moves only the struck half moves no triangle of the other half.
    for k in [shape.s_windshield, shape.s_roof_front, shape.s_roof_rear, shape.s_rear_window, 0.5 * l] {
        st.push(k);
    }
    for axle in [shape.s_front_axle, shape.s_rear_axle] {
        for d in [-0.36, -0.24, -0.12, 0.0, 0.12, 0.24, 0.36] {
            st.push(axle + d * (shape.wheel_radius + 0.05) / 0.36);
        }
    }
    st.retain(|v| (0.0..=l).contains(v));
    // Drop stations crowding the centre ring, then near-duplicates (the centre ring always stays).
    let centre = 0.5 * l;
    st.retain(|v| *v == centre || (*v - centre).abs() >= 0.015);
    st.sort_by(f64::total_cmp);
    st.dedup_by(|a, b| (*a - *b).abs() < 0.015 && *a != centre);

    let rings: Vec<Vec<[f32; 3]>> = st.iter().map(|&s| ring(shape, s, x_of(s))).collect();
    // Subdivide the end faces: rings scaled towards their centroid, slightly domed outwards.
    let shrink = |r: &Vec<[f32; 3]>, k: f32, dx: f32| -> Vec<[f32; 3]> {
        let mut c = [0.0f32; 3];
        for p in r {
            for i in 0..3 {
                c[i] += p[i] / r.len() as f32;
            }
        }
        r.iter().map(|p| [p[0] + dx, c[1] + k * (p[1] - c[1]), c[2] + k * (p[2] - c[2])]).collect()
    };
    let mut all = Vec::with_capacity(rings.len() + 6);
    let first = &rings[0];
    for (k, dx) in [(0.25f32, 0.03f32), (0.5, 0.025), (0.75, 0.015)] {
        all.push(shrink(first, k, dx));
    }
    let cap_front = all.len();
    all.extend(rings.iter().cloned());
    let cap_rear = all.len();
    let last = &rings[rings.len() - 1];
    for (k, dx) in [(0.75f32, -0.015f32), (0.5, -0.025), (0.25, -0.03)] {
        all.push(shrink(last, k, dx));
    }
    let glass = Surface::new(Material::Glass, 0.08);
    let trim = Surface::new(Material::Plastic, 0.12);
    let stations = st.clone();
    let surface = |i: usize, j: usize| -> Surface {
        if i < cap_front || i + 1 >= cap_rear {
            // End faces: bumper at the bottom, paint above.
            return shape.paint;
        }
        let s_mid = 0.5 * (stations[i - cap_front] + stations[(i + 1 - cap_front).min(stations.len() - 1)]);
        let [side_r, green_r, top_r, green_l, side_l] = ranges();
        let in_green_side = green_r.contains(&j) || green_l.contains(&j);
        let in_top = top_r.contains(&j);
        let windshield = s_mid > shape.s_windshield + 0.03 && s_mid < shape.s_roof_front - 0.03;
        let rear_window = s_mid > shape.s_roof_rear + 0.05 && s_mid < shape.s_rear_window - 0.04;
        let side_window = s_mid > shape.s_roof_front + 0.06 && s_mid < shape.s_roof_rear - 0.1;
        let b_pillar = {
            let mid = 0.5 * (shape.s_roof_front + shape.s_roof_rear);
            (s_mid - mid).abs() < 0.06 && shape.s_roof_rear - shape.s_roof_front > 1.2
        };
        if in_green_side {
            // The sill (first sub-band) stays paint.
            let k = if green_r.contains(&j) { j - green_r.start } else { green_l.end - 1 - j };
            if side_window && !b_pillar && k > 0 {
                return glass;
            }
            return shape.paint;
        }
        if in_top {
            let edge = j == top_r.start || j + 1 == top_r.end;
            if (windshield || rear_window) && !edge {
                return glass;
            }
            return shape.paint;
        }
        if side_r.contains(&j) || side_l.contains(&j) {
            let bumper = (s_mid < 0.18 || s_mid > shape.length - 0.18) && {
                let k = if side_r.contains(&j) { j - side_r.start } else { side_l.end - 1 - j };
                k < 2
            };
            return if bumper { trim } else { shape.paint };
        }
        trim
    };
    let mut body = Mesh::new();
    body.add_loft(&all, surface, shape.paint);

    // Mirrors at the windshield base.
    let mx = x_of(shape.s_windshield + 0.12);
    let mz = shape.belt(shape.s_windshield + 0.12) + 0.08;
    for sy in [-1.0f64, 1.0] {
        body.add_oriented_box([mx, sy * (0.5 * shape.width + 0.09), mz], [0.06, 0.09, 0.07], 0.0, shape.paint);
    }
    add_interior(&mut body, shape);

    let mut wheels = Mesh::new();
    let tire = Surface::new(Material::Tire, 0.05);
    let mut rng = noise::stream(seed, noise::salt("rim"));
    let rim = Surface::new(Material::Metal, rng.uniform(0.25, 0.45) as f32);
    for axle in [shape.s_front_axle, shape.s_rear_axle] {
        let hw = shape.half_width(axle);
        for sy in [-1.0f32, 1.0] {
            let y_out = sy * (hw as f32 - 0.01);
            let base = [x_of(axle) as f32, y_out, shape.wheel_radius as f32];
            wheels.add_cylinder(
                base,
                [0.0, -sy, 0.0],
                shape.wheel_radius as f32,
                shape.wheel_width as f32,
                14,
                [tire, rim],
            );
        }
    }
    CarMesh { body, wheels }
}

/// Quad index ranges of a ring: right lower side, right greenhouse, top, left greenhouse, left lower side.
type Bands = [std::ops::Range<usize>; 5];

fn ranges() -> Bands {
    // Quad j joins ring vertex j to j + 1. Vertex order: right lower side (SIDE + 1 points, bottom to shoulder),
    // right greenhouse (GREEN points), top (TOP points, right to left), left greenhouse, left lower side,
    // bottom (BOTTOM points, left to right).
    let side_r = 0..SIDE;
    let green_r = SIDE..SIDE + GREEN;
    let top_r = SIDE + GREEN..SIDE + GREEN + TOP + 1;
    let green_l = top_r.end..top_r.end + GREEN;
    let side_l = green_l.end..green_l.end + SIDE;
    [side_r, green_r, top_r, green_l, side_l]
}

/// The cross-section ring at distance `s` from the front (local x = `x`).
fn ring(shape: &CarShape, s: f64, x: f64) -> Vec<[f32; 3]> {
    let zb = shape.bottom(s);
    let zt = shape.top(s);
    let zbelt = shape.belt(s).min(zt);
    let w = shape.half_width(s);
    let scale = w / (0.5 * shape.width);
    let wr = (w - shape.roof_inset * scale).max(0.2);
    let round = 0.06 * scale;
    let mut pts: Vec<(f64, f64)> = Vec::with_capacity(32);
    // Right lower side: bottom edge to shoulder (SIDE + 1 points).
    let side_pts: Vec<(f64, f64)> = (0..=SIDE)
        .map(|k| {
            let u = k as f64 / SIDE as f64;
            let z = zb + u * (zbelt - zb);
            // A slight bulge at mid height, pulled in at the bottom and shoulder.
            let bulge = 0.02 * scale * (std::f64::consts::PI * u).sin();
            let pull = if k == 0 {
                round
            } else if k == SIDE {
                0.5 * round
            } else {
                0.0
            };
            (-(w - 0.02 * scale + bulge - pull), z)
        })
        .collect();
    pts.extend(side_pts.iter().copied());
    // Right greenhouse: from the shoulder to the roof edge.
    let g_top = zt.max(zbelt);
    let shoulder = w - 0.02 * scale - 0.5 * round;
    for k in 1..=GREEN {
        let u = k as f64 / GREEN as f64;
        let y = -(shoulder + u * (wr - shoulder));
        pts.push((y, zbelt + u * (g_top - zbelt)));
    }
    // Top across, right to left, with crown: TOP points strictly between the roof edges.
    for k in 1..=TOP {
        let u = k as f64 / (TOP + 1) as f64;
        let y = -wr + 2.0 * wr * u;
        let crown = shape.crown * (1.0 - (y / wr).powi(2));
        pts.push((y, g_top + crown));
    }
    // Left greenhouse, roof edge down to the shoulder (GREEN + 1 points).
    for k in (0..=GREEN).rev() {
        let u = k as f64 / GREEN as f64;
        let y = shoulder + u * (wr - shoulder);
        pts.push((y, zbelt + u * (g_top - zbelt)));
    }
    // Left lower side, shoulder to bottom edge (mirror of the right one, skipping the shared shoulder).
    for &(y, z) in side_pts.iter().rev().skip(1) {
        pts.push((-y, z));
    }
    // Bottom, left to right.
    for k in 1..=BOTTOM {
        let u = k as f64 / (BOTTOM + 1) as f64;
        let y = (w - round) - 2.0 * (w - round) * u;
        pts.push((y, zb));
    }
    pts.into_iter().map(|(y, z)| [x as f32, y as f32, z as f32]).collect()
}

fn add_interior(m: &mut Mesh, shape: &CarShape) {
    let inner = Surface::new(Material::Interior, 0.15);
    let l = shape.length;
    let x_of = |s: f64| 0.5 * l - s;
    let cabin = shape.s_rear_window.min(shape.s_roof_rear + 0.3) - shape.s_roof_front;
    if cabin < 0.6 {
        return;
    }
    let floor = shape.clearance + 0.25;
    let belt = shape.belt_height;
    let hw = 0.5 * shape.width - 0.12;
    // Dashboard, in two halves so that no box straddles the y = 0 plane (see `build`).
    let sd = shape.s_windshield + 0.15;
    for (y0, y1) in [(-hw, 0.0), (0.0, hw)] {
        m.add_box(
            [x_of(sd + 0.3) as f32, y0 as f32, (belt - 0.25) as f32],
            [x_of(sd) as f32, y1 as f32, (belt + 0.03) as f32],
            inner,
        );
    }
    // Seats: backrests of the front row and, when there is room, a rear bench.
    let front = shape.s_roof_front + 0.55;
    let rows: &[f64] = if cabin > 1.6 { &[0.0, 0.85] } else { &[0.0] };
    for &off in rows {
        let s = front + off;
        if s > shape.s_rear_window - 0.2 {
            continue;
        }
        let top = (shape.height - 0.18).max(belt + 0.1);
        for sy in [-1.0f64, 1.0] {
            let yc = sy * 0.3 * shape.width * 0.9;
            m.add_oriented_box([x_of(s), yc, 0.5 * (floor + top)], [0.08, 0.24, 0.5 * (top - floor)], 0.0, inner);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_model_fits_its_box_and_has_glass() {
        let mut rng = SplitMix64::new(11);
        for model in CarModel::NORMAL.iter().chain(CarModel::RARE.iter()).chain(CarModel::US.iter()) {
            let shape = CarShape::random(*model, &mut rng);
            let car = build(&shape, 1);
            let (lo, hi) = car.body.bounds().unwrap();
            let tol = 0.04;
            assert!((f64::from(hi[0]) - 0.5 * shape.length).abs() < tol, "{model:?} front {}", hi[0]);
            assert!((f64::from(lo[0]) + 0.5 * shape.length).abs() < tol, "{model:?} rear {}", lo[0]);
            assert!(f64::from(hi[2]) <= shape.height + shape.crown + 0.01, "{model:?} roof {}", hi[2]);
            assert!(f64::from(hi[2]) > shape.height - 0.05, "{model:?} roof {}", hi[2]);
            assert!(lo[2] >= 0.0);
            let glass = car.body.surfaces.iter().filter(|s| s.material == Material::Glass).count();
            assert!(glass > 20, "{model:?} has {glass} glass triangles");
            let (wlo, whi) = car.wheels.bounds().unwrap();
            assert!(wlo[2].abs() < 0.03, "wheels touch the ground: {}", wlo[2]);
            assert!(f64::from(whi[1]) <= 0.5 * shape.width + 1e-3);
            // The body without mirrors is inside the half width.
            let inside = car.body.vertices.iter().filter(|v| f64::from(v[1].abs()) > 0.5 * shape.width + 0.01).count();
            assert!(inside <= 16, "{model:?}: {inside} vertices outside the width (only mirrors may be)");
        }
    }

    #[test]
    fn no_triangle_straddles_the_symmetry_planes() {
        let mut rng = SplitMix64::new(5);
        for model in CarModel::NORMAL.iter().chain(CarModel::RARE.iter()).chain(CarModel::US.iter()) {
            let shape = CarShape::random(*model, &mut rng);
            let body = build(&shape, 1).body;
            for (t, surface) in body.triangles.iter().zip(&body.surfaces) {
                // Seat backs may straddle x = 0: they lie within 0.15 m of it, where no damage reaches.
                if surface.material == Material::Interior {
                    continue;
                }
                let v = t.map(|i| body.vertices[i as usize]);
                for k in 0..2 {
                    let pos = v.iter().any(|p| p[k] > 1e-5);
                    let neg = v.iter().any(|p| p[k] < -1e-5);
                    assert!(!(pos && neg), "{model:?}: triangle {v:?} straddles axis {k}");
                }
            }
        }
    }

    #[test]
    fn the_crashd_rare_mix_draws_every_rare_style_by_its_weight() {
        let total: usize = CarModel::CRASHD_RARE_MIX.iter().map(|(_, w)| w).sum();
        assert_eq!(total, CarModel::CRASHD_RARE_TOTAL);
        let mut counts = std::collections::HashMap::new();
        for draw in 0..CarModel::CRASHD_RARE_TOTAL {
            *counts.entry(CarModel::crashd_rare(draw)).or_insert(0usize) += 1;
        }
        for model in CarModel::RARE {
            let weight = CarModel::CRASHD_RARE_MIX.iter().find(|(m, _)| *m == model).map(|(_, w)| *w);
            assert_eq!(counts.get(&model).copied(), weight, "{}", model.name());
        }
        assert_eq!(CarModel::crashd_rare(CarModel::CRASHD_RARE_TOTAL + 3), CarModel::Microvan);
    }

    #[test]
    fn rare_and_normal_differ_in_proportions() {
        let mut rng = SplitMix64::new(2);
        let city = CarShape::random(CarModel::CityCar, &mut rng);
        let sedan = CarShape::random(CarModel::Sedan, &mut rng);
        let wedge = CarShape::random(CarModel::WedgeSports, &mut rng);
        assert!(city.length < 3.0 && sedan.length > 4.4);
        assert!(wedge.height < 1.2);
        assert!(CarModel::Muscle.is_rare() && !CarModel::Suv.is_rare());
        assert!(CarModel::US.iter().all(|m| !m.is_rare()));
    }

    #[test]
    fn the_us_mix_follows_its_shares_and_the_kitti_mix_is_the_old_draw() {
        let total: f64 = VehicleMix::US_SHARES.iter().map(|(_, s)| s).sum();
        assert!((total - 1.0).abs() < 1e-12, "{total}");
        let mut rng = SplitMix64::new(9);
        let n = 20_000;
        let mut count = std::collections::BTreeMap::new();
        for _ in 0..n {
            *count.entry(VehicleMix::Us.draw(&mut rng)).or_insert(0usize) += 1;
        }
        for (model, share) in VehicleMix::US_SHARES {
            let got = count.get(&model).copied().unwrap_or(0) as f64 / f64::from(n);
            assert!((got - share).abs() < 0.015, "{model:?}: {got} vs {share}");
        }
        let (mut a, mut b) = (SplitMix64::new(4), SplitMix64::new(4));
        for _ in 0..50 {
            assert_eq!(VehicleMix::Kitti.draw(&mut a), CarModel::NORMAL[b.below(5)]);
        }
        // US styles are bigger than the European ones they stand beside.
        let mut rng = SplitMix64::new(3);
        let mean = |models: &[CarModel], rng: &mut SplitMix64| {
            let mut v = [0.0; 3];
            for _ in 0..40 {
                for m in models {
                    let s = CarShape::random(*m, rng);
                    v[0] += s.length;
                    v[1] += s.width;
                    v[2] += s.height;
                }
            }
            v.map(|x| x / (40 * models.len()) as f64)
        };
        let (eu, us) = (mean(&CarModel::NORMAL, &mut rng), mean(&CarModel::US, &mut rng));
        assert!(us[0] > eu[0] + 0.6 && us[1] > eu[1] + 0.1 && us[2] > eu[2] + 0.2, "{eu:?} {us:?}");
    }
}
