//! Scene layout: KITTI-like and Waymo-like streets (road, sidewalks, buildings, walls, vegetation, poles,
//! pedestrians, cyclists, 0-15 parked and driving cars) and CrashD-like empty lots (1-5 damaged cars and their
//! clean twins). Scenes are laid out in the LiDAR frame of their sensor.

use nalgebra::Vector3;
use vfield_geom::Box3;
use vfield_geom::rng::SplitMix64;

use crate::car::{self, CarModel, CarShape, VehicleMix};
use crate::clutter;
use crate::damage::{Damage, DamageKind, Severity};
use crate::ground::{CrossStreet, Ground, GroundStyle};
use crate::mesh::{Material, Mesh, Surface};
use crate::noise;
use crate::sensor::{KITTI_MOUNT_HEIGHT_M, WAYMO_VEHICLE_FROM_SENSOR_M};
use crate::world::{Instance, World};

/// Labelled object classes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ObjectClass {
    /// `Car`.
    Car,
    /// `Pedestrian`.
    Pedestrian,
    /// `Cyclist`.
    Cyclist,
}

impl ObjectClass {
    /// KITTI class name.
    #[must_use]
    pub fn kitti_name(self) -> &'static str {
        match self {
            Self::Car => "Car",
            Self::Pedestrian => "Pedestrian",
            Self::Cyclist => "Cyclist",
        }
    }
}

/// What the scene knows about a car.
#[derive(Debug, Clone, PartialEq)]
pub struct CarInfo {
    /// Body parameters.
    pub shape: CarShape,
    /// The damage, when the car is damaged in this scene.
    pub damage: Option<Damage>,
    /// Parked (true) or in a driving lane.
    pub parked: bool,
}

/// A labelled object of a scene.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneObject {
    /// Class.
    pub class: ObjectClass,
    /// The label box in the LiDAR frame (the undamaged body's extent for cars).
    pub box3: Box3,
    /// Index of its mesh among the world's instances.
    pub instance: usize,
    /// Car details.
    pub car: Option<CarInfo>,
}

/// A scene ready to render: ground, meshes (instance `i` = `meshes[i]`) and labelled objects.
#[derive(Debug, Clone)]
pub struct Scene {
    /// The world to cast rays through.
    pub world: World,
    /// Labelled objects.
    pub objects: Vec<SceneObject>,
}

/// Whether the footprints of `a` and `b`, each grown by `margin`, overlap (separating axis test).
#[must_use]
pub fn bev_overlap(a: &Box3, b: &Box3, margin: f64) -> bool {
    let grow = |x: &Box3| Box3 { size: Vector3::new(x.size.x + 2.0 * margin, x.size.y + 2.0 * margin, x.size.z), ..*x };
    let (a, b) = (grow(a), grow(b));
    let (ca, cb) = (a.bev_corners(), b.bev_corners());
    for yaw in [a.yaw, b.yaw] {
        for axis in [[yaw.cos(), yaw.sin()], [-yaw.sin(), yaw.cos()]] {
            let proj = |c: &[nalgebra::Point2<f64>; 4]| {
                c.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                    let v = p.x * axis[0] + p.y * axis[1];
                    (lo.min(v), hi.max(v))
                })
            };
            let (a0, a1) = proj(&ca);
            let (b0, b1) = (proj(&cb).0, proj(&cb).1);
            if a1 < b0 || b1 < a0 {
                return false;
            }
        }
    }
    true
}

/// The recording car's footprint (kept clear of objects).
fn ego_box() -> Box3 {
    Box3::new([0.2, 0.0, -0.9], [5.0, 2.0, 1.6], 0.0)
}

/// What differs between the street domains: where the ground is, the recording car, the lanes, the cars.
#[derive(Debug, Clone, PartialEq)]
pub struct StreetDomain {
    /// Ground height under the sensor in its LiDAR frame (minus its mounting height), metres.
    pub ground_z_m: f64,
    /// The recording car's footprint in the LiDAR frame, kept clear of objects (only its BEV extent counts).
    pub ego_footprint: Box3,
    /// Range of the lane width, metres.
    pub lane_width_m: (f64, f64),
    /// Where the normal cars' styles come from.
    pub vehicles: VehicleMix,
}

impl StreetDomain {
    /// KITTI-like streets in Karlsruhe: the HDL-64E 1.73 m above the ground, the VW Passat, 3.0-3.6 m lanes,
    /// European cars.
    #[must_use]
    pub fn kitti() -> Self {
        Self {
            ground_z_m: -KITTI_MOUNT_HEIGHT_M,
            ego_footprint: ego_box(),
            lane_width_m: (3.0, 3.6),
            vehicles: VehicleMix::Kitti,
        }
    }

    /// Waymo-like streets in the US: the top LiDAR 2.184 m above the ground, the Chrysler Pacifica (5.18 x
    /// 2.02 m, the sensor 1.43 m ahead of its rear axle), 3.4-3.8 m lanes (12 ft = 3.66 m is the US standard), the
    /// US vehicle mix.
    #[must_use]
    pub fn waymo() -> Self {
        let [ax, _, h] = WAYMO_VEHICLE_FROM_SENSOR_M;
        // Rear bumper 1.06 m behind the rear axle, front bumper 4.12 m ahead of it.
        let (rear, front) = (-1.06 - ax, 4.12 - ax);
        Self {
            ground_z_m: -h,
            ego_footprint: Box3::new([0.5 * (rear + front), 0.0, -0.5 * h], [front - rear, 2.05, 1.8], 0.0),
            lane_width_m: (3.4, 3.8),
            vehicles: VehicleMix::Us,
        }
    }
}

/// A built car placed in the world: its mesh in the LiDAR frame and its label box.
fn place_car(
    shape: &CarShape,
    damage: Option<&Damage>,
    center_xy: [f64; 2],
    yaw: f64,
    ground: &Ground,
    seed: u64,
) -> (Mesh, Box3) {
    let mut cm = car::build(shape, seed);
    // Label box from the clean body: a damaged car keeps the box of its repaired twin.
    let (lo, hi) = cm.merged().bounds().unwrap_or(([0.0; 3], [0.0; 3]));
    if let Some(d) = damage {
        d.apply(&mut cm.body.vertices, shape.length, shape.width);
    }
    let mut mesh = cm.merged();
    // Stand on the ground under the wheels (the body stays upright: labels are gravity aligned).
    let (s, c) = yaw.sin_cos();
    let mut z = 0.0;
    for (dx, dy) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
        let (lx, ly) = (dx * 0.5 * (shape.s_rear_axle - shape.s_front_axle), dy * 0.4 * shape.width);
        z += 0.25 * ground.height(center_xy[0] + c * lx - s * ly, center_xy[1] + s * lx + c * ly).0;
    }
    let z = z - 0.01;
    mesh.place(yaw, [center_xy[0], center_xy[1], z]);
    let (lx, hx) = (f64::from(lo[0]), f64::from(hi[0]));
    let mid = 0.5 * (lx + hx);
    let center = [center_xy[0] + c * mid, center_xy[1] + s * mid, z + 0.5 * (f64::from(lo[2]) + f64::from(hi[2]))];
    let size = [hx - lx, shape.width, f64::from(hi[2] - lo[2])];
    (mesh, Box3::new(center, size, vfield_geom::wrap_angle(yaw)))
}

fn label_box_of(mesh: &Mesh, center_xy: [f64; 2], yaw: f64, z: f64) -> Box3 {
    let (lo, hi) = mesh.bounds().unwrap_or(([0.0; 3], [0.0; 3]));
    let (s, c) = yaw.sin_cos();
    let (mx, my) = (0.5 * f64::from(lo[0] + hi[0]), 0.5 * f64::from(lo[1] + hi[1]));
    Box3::new(
        [center_xy[0] + c * mx - s * my, center_xy[1] + s * mx + c * my, z + 0.5 * f64::from(lo[2] + hi[2])],
        [f64::from(hi[0] - lo[0]), f64::from(hi[1] - lo[1]), f64::from(hi[2] - lo[2])],
        vfield_geom::wrap_angle(yaw),
    )
}

/// Street-scene knobs.
#[derive(Debug, Clone, PartialEq)]
pub struct StreetConfig {
    /// Largest number of cars (the count is uniform in `0..=max_cars`).
    pub max_cars: usize,
    /// Share of rare cars among the cars.
    pub rare_share: f64,
    /// Largest number of pedestrians.
    pub max_pedestrians: usize,
    /// Largest number of cyclists.
    pub max_cyclists: usize,
}

impl Default for StreetConfig {
    fn default() -> Self {
        Self { max_cars: 15, rare_share: 0.1, max_pedestrians: 5, max_cyclists: 2 }
    }
}

/// Road-frame helper: `(u along, v lateral)` -> LiDAR `(x, y)`.
#[derive(Debug, Clone, Copy)]
struct RoadFrame {
    dir: f64,
}

/// Parking along one curb: a strip `depth_m` deep, cars parallel to the road (`angle_rad` `None`) or in bays at
/// `angle_rad` to it (angled or perpendicular parking).
#[derive(Debug, Clone, Copy)]
struct Parking {
    depth_m: f64,
    angle_rad: Option<f64>,
}

impl Parking {
    /// None (40 %), parallel (48 %, a 2.2 m lane) or bays at 40-90 degrees (12 %, 5.5 m deep).
    fn draw(rng: &mut SplitMix64) -> Self {
        match rng.next_f64() {
            u if u < 0.48 => Self { depth_m: 2.2, angle_rad: None },
            u if u < 0.6 => Self { depth_m: 5.5, angle_rad: Some(rng.uniform(40f64, 90.0).to_radians()) },
            _ => Self { depth_m: 0.0, angle_rad: None },
        }
    }
}

impl RoadFrame {
    fn xy(self, u: f64, v: f64) -> [f64; 2] {
        let (s, c) = self.dir.sin_cos();
        [c * u - s * v, s * u + c * v]
    }
}

/// A KITTI-like street scene from `seed`.
#[must_use]
pub fn street_scene(seed: u64, cfg: &StreetConfig) -> Scene {
    street_scene_in(seed, cfg, &StreetDomain::kitti())
}

/// A street scene of `domain` from `seed` (with [`StreetDomain::kitti`], exactly [`street_scene`]).
#[must_use]
pub fn street_scene_in(seed: u64, cfg: &StreetConfig, domain: &StreetDomain) -> Scene {
    let mut rng = noise::stream(seed, noise::salt("street"));
    let road = RoadFrame { dir: rng.uniform(-0.08, 0.08) };
    let lanes = [1usize, 2, 2, 2, 2, 3, 3, 4][rng.below(8)];
    let lane_w = rng.uniform(domain.lane_width_m.0, domain.lane_width_m.1);
    let ego_lane = rng.below(lanes.div_ceil(2));
    let parking_r = Parking::draw(&mut rng);
    let parking_l = Parking::draw(&mut rng);
    let (park_r, park_l) = (parking_r.depth_m, parking_l.depth_m);
    // A junction ahead in some scenes: a cross street at right angles, a gap in the frontage on both sides, and
    // cars crossing or turning on it, so that the sensor sees cars at every heading, as in the KITTI drives.
    let cross = if rng.next_f64() < 0.5 {
        Some(CrossStreet { along_m: rng.uniform(8.0, 36.0), half_width_m: rng.uniform(3.5, 7.0) })
    } else {
        None
    };
    // Where a stretch `[u0, u1]` of frontage would reach into the cross street: the first free `u` past it.
    let past_cross = |u0: f64, u1: f64, margin: f64| {
        cross.filter(|x| x.meets(u0, u1, margin)).map(|x| x.along_m + x.half_width_m + margin)
    };
    let v_right = -(ego_lane as f64 * lane_w + 0.5 * lane_w) - park_r;
    let v_left = v_right + park_r + lanes as f64 * lane_w + park_l;
    let v_mid = 0.5 * (v_right + v_left);
    let half = 0.5 * (v_left - v_right);
    let ground = Ground {
        z0_m: domain.ground_z_m,
        slope: [rng.uniform(-0.015, 0.015), rng.uniform(-0.01, 0.01)],
        bump_m: rng.uniform(0.01, 0.05),
        bump_wavelength_m: rng.uniform(3.0, 8.0),
        rough_m: rng.uniform(0.003, 0.012),
        seed: rng.next_u64(),
        style: GroundStyle::Street {
            dir_rad: road.dir,
            origin_xy: road.xy(0.0, v_mid),
            half_width_m: half,
            lane_width_m: lane_w,
            asphalt_albedo: rng.uniform(0.12, 0.26) as f32,
            verge_albedo: rng.uniform(0.2, 0.45) as f32,
            cross,
        },
    };
    // Scene type: 0 city (dense buildings), 1 residential (gardens, trees), 2 rural road (vegetation).
    let kind = match rng.next_f64() {
        u if u < 0.55 => 0,
        u if u < 0.9 => 1,
        _ => 2,
    };
    let mut meshes: Vec<Mesh> = Vec::new();
    let mut objects: Vec<SceneObject> = Vec::new();
    let mut occupied: Vec<Box3> = vec![domain.ego_footprint];
    let u_range: (f64, f64) = (-70.0, 90.0);

    for side in [-1.0f64, 1.0] {
        let edge = if side < 0.0 { v_right } else { v_left };
        let sidewalk = if kind == 2 { 0.0 } else { rng.uniform(1.5, 3.5) };
        if sidewalk > 0.0 {
            // Raised sidewalk in 40 m slabs.
            let curb = Surface::new(Material::Concrete, rng.uniform(0.25, 0.45) as f32);
            let mut u = u_range.0;
            while u < u_range.1 {
                let mut m = Mesh::new();
                let (u0, mut u1) = (u, (u + 40.0).min(u_range.1));
                if let Some(x) = cross.filter(|x| x.meets(u0, u1, 0.0)) {
                    // The sidewalk stops at the cross street and goes on beyond it.
                    let (lo, hi) = (x.along_m - x.half_width_m, x.along_m + x.half_width_m);
                    if u0 >= lo {
                        u = hi;
                        continue;
                    }
                    u1 = lo;
                }
                let (va, vb) = (edge, edge + side * sidewalk);
                let (vlo, vhi) = (va.min(vb), va.max(vb));
                let c = road.xy(0.5 * (u0 + u1), 0.5 * (vlo + vhi));
                let zc = ground.height(c[0], c[1]).0;
                m.add_oriented_box([c[0], c[1], zc - 0.1], [0.5 * (u1 - u0), 0.5 * (vhi - vlo), 0.22], road.dir, curb);
                meshes.push(m);
                u = u1;
            }
        }
        let front = edge + side * (sidewalk + if kind == 0 { rng.uniform(0.0, 1.0) } else { rng.uniform(1.0, 5.0) });
        // Frontage: buildings, walls, hedges and gaps along the road.
        let mut u = u_range.0 + rng.uniform(0.0, 10.0);
        while u < u_range.1 {
            let pick = rng.next_f64();
            let (p_building, p_wall, p_green) = match kind {
                0 => (0.75, 0.1, 0.05),
                1 => (0.45, 0.2, 0.25),
                _ => (0.05, 0.15, 0.55),
            };
            if pick < p_building {
                let l = rng.uniform(8.0, 35.0);
                let depth = rng.uniform(8.0, 15.0);
                let h = if kind == 0 { rng.uniform(6.0, 22.0) } else { rng.uniform(4.0, 10.0) };
                let setback = rng.uniform(0.0, if kind == 0 { 1.0 } else { 4.0 });
                if let Some(next) = past_cross(u, u + l, 1.0) {
                    u = next;
                    continue;
                }
                let v = front + side * (setback + 0.5 * depth);
                let c = road.xy(u + 0.5 * l, v);
                let mut m = clutter::building(l, depth, h, &mut rng);
                m.place(road.dir, [c[0], c[1], ground.height(c[0], c[1]).0]);
                meshes.push(m);
                u += l + rng.uniform(0.0, 4.0);
            } else if pick < p_building + p_wall {
                let l = rng.uniform(6.0, 25.0);
                if let Some(next) = past_cross(u, u + l, 1.0) {
                    u = next;
                    continue;
                }
                let c = road.xy(u + 0.5 * l, front);
                let mut m = clutter::wall(l, rng.uniform(0.1, 0.3), rng.uniform(0.6, 2.2), &mut rng);
                m.place(road.dir, [c[0], c[1], ground.height(c[0], c[1]).0]);
                meshes.push(m);
                u += l + rng.uniform(0.0, 3.0);
            } else if pick < p_building + p_wall + p_green {
                let l = rng.uniform(6.0, 25.0);
                if let Some(next) = past_cross(u, u + l, 3.0) {
                    u = next;
                    continue;
                }
                let mut du = 0.0;
                while du < l {
                    let v = front + side * rng.uniform(0.5, 3.0);
                    let c = road.xy(u + du, v);
                    let mut m = if rng.next_f64() < 0.35 { clutter::tree(&mut rng) } else { clutter::bush(&mut rng) };
                    m.place(rng.uniform(0.0, std::f64::consts::TAU), [c[0], c[1], ground.height(c[0], c[1]).0]);
                    meshes.push(m);
                    du += rng.uniform(1.0, 4.0);
                }
                u += l;
            } else {
                u += rng.uniform(4.0, 15.0);
            }
        }
        // Street trees and poles along the sidewalk / verge.
        let tree_line = rng.next_f64() < if kind == 1 { 0.7 } else { 0.4 };
        let v_line = edge + side * if sidewalk > 0.0 { 0.7 } else { 1.5 };
        let mut u = u_range.0 + rng.uniform(0.0, 8.0);
        while tree_line && u < u_range.1 {
            if let Some(next) = past_cross(u, u, 3.0) {
                u = next;
                continue;
            }
            let c = road.xy(u, v_line + side * rng.uniform(0.0, 0.4));
            let mut m = clutter::tree(&mut rng);
            m.place(rng.uniform(0.0, std::f64::consts::TAU), [c[0], c[1], ground.height(c[0], c[1]).0]);
            occupied.push(Box3::new([c[0], c[1], 0.0], [0.8, 0.8, 1.0], 0.0));
            meshes.push(m);
            u += rng.uniform(7.0, 15.0);
        }
        let mut u = u_range.0 + rng.uniform(0.0, 20.0);
        while u < u_range.1 {
            if let Some(next) = past_cross(u, u, 1.0) {
                u = next;
                continue;
            }
            let c = road.xy(u, edge + side * 0.35);
            let mut m = clutter::pole(&mut rng);
            let yaw = road.dir + if side < 0.0 { std::f64::consts::PI } else { 0.0 };
            m.place(yaw + std::f64::consts::FRAC_PI_2, [c[0], c[1], ground.height(c[0], c[1]).0]);
            occupied.push(Box3::new([c[0], c[1], 0.0], [0.4, 0.4, 1.0], 0.0));
            meshes.push(m);
            u += rng.uniform(12.0, 40.0);
        }
    }

    // The far ends of the street: a T-junction frontage or a tree line across the road, so the upper beams
    // looking along the street meet something, as in the KITTI drives.
    for dir in [-1.0f64, 1.0] {
        if rng.next_f64() < 0.25 {
            continue;
        }
        let u_end = dir * rng.uniform(45.0, 100.0);
        let mut v = v_right - 40.0;
        while v < v_left + 40.0 {
            let w = rng.uniform(8.0, 25.0);
            let c = road.xy(u_end + dir * 6.0, v + 0.5 * w);
            let mut m = if kind == 2 || rng.next_f64() < 0.3 {
                clutter::tree(&mut rng)
            } else {
                let h = rng.uniform(5.0, 20.0);
                clutter::building(12.0, w, h, &mut rng)
            };
            m.place(road.dir, [c[0], c[1], ground.height(c[0], c[1]).0]);
            // Cars keep out of it (the car loop draws positions up to 75 m ahead).
            occupied.push(Box3::new([c[0], c[1], 0.0], [12.0, w, 1.0], road.dir));
            meshes.push(m);
            v += w + rng.uniform(0.0, 6.0);
        }
    }

    // Cars: parked along the curbs (parallel or in angled bays), driving in the lanes, and at a junction crossing
    // or turning, without overlap.
    let n_cars = rng.below(cfg.max_cars + 1);
    let lanes_same = lanes.div_ceil(2);
    for _ in 0..n_cars {
        for _attempt in 0..20 {
            let model = if rng.next_f64() < cfg.rare_share {
                CarModel::RARE[rng.below(5)]
            } else {
                domain.vehicles.draw(&mut rng)
            };
            let shape = CarShape::random(model, &mut rng);
            let at_junction = cross.filter(|_| rng.next_f64() < 0.4);
            let u = rng.uniform(-35.0, 75.0);
            let parked_side = if park_r > 0.0 && park_l > 0.0 {
                Some(if rng.next_f64() < 0.5 { -1.0 } else { 1.0 })
            } else if park_r > 0.0 {
                Some(-1.0)
            } else if park_l > 0.0 {
                Some(1.0)
            } else {
                None
            };
            let parked = at_junction.is_none() && parked_side.is_some() && rng.next_f64() < 0.6;
            let (u, v, yaw) = if let Some(x) = at_junction {
                if rng.next_f64() < 0.6 {
                    // Crossing: one lane each way on the cross street, keeping to the right.
                    let dir = if rng.next_f64() < 0.5 { 1.0 } else { -1.0 };
                    let u = x.along_m + dir * 0.5 * x.half_width_m + rng.uniform(-0.3, 0.3);
                    let v = rng.uniform(v_right - 25.0, v_left + 25.0);
                    (u, v, road.dir + dir * std::f64::consts::FRAC_PI_2 + rng.uniform(-0.05, 0.05))
                } else {
                    // Turning in the junction: anywhere between along the road and across it.
                    let u = x.along_m + rng.uniform(-0.6, 0.6) * x.half_width_m;
                    let v = rng.uniform(v_right + park_r, v_left - park_l);
                    let base = if rng.next_f64() < 0.5 { 0.0 } else { std::f64::consts::PI };
                    let turn = rng.uniform(0.25, 1.3) * if rng.next_f64() < 0.5 { 1.0 } else { -1.0 };
                    (u, v, road.dir + base + turn)
                }
            } else if let (true, Some(side)) = (parked, parked_side) {
                let parking = if side < 0.0 { parking_r } else { parking_l };
                let v = if side < 0.0 { v_right + 0.5 * parking.depth_m } else { v_left - 0.5 * parking.depth_m };
                let v = v + rng.uniform(-0.15, 0.15);
                if let Some(theta) = parking.angle_rad {
                    // Nose first into the bay (a fifth backed in): turned off the lane's direction of travel
                    // towards the curb.
                    let flip = if rng.next_f64() < 0.8 { 0.0 } else { std::f64::consts::PI };
                    let base = if side < 0.0 { -theta } else { std::f64::consts::PI - theta };
                    (u, v, road.dir + base + flip + rng.uniform(-0.05, 0.05))
                } else {
                    let flip = if rng.next_f64() < 0.75 { 0.0 } else { std::f64::consts::PI };
                    (u, v, road.dir + flip + rng.uniform(-0.05, 0.05))
                }
            } else {
                let lane = rng.below(lanes);
                let v = v_right + park_r + (lane as f64 + 0.5) * lane_w + rng.uniform(-0.3, 0.3);
                let flip = if lane < lanes_same { 0.0 } else { std::f64::consts::PI };
                (u, v, road.dir + flip + rng.uniform(-0.03, 0.03))
            };
            let xy = road.xy(u, v);
            let car_seed = rng.next_u64();
            let probe = Box3::new([xy[0], xy[1], 0.0], [shape.length, shape.width, 1.5], yaw);
            if occupied.iter().any(|o| bev_overlap(o, &probe, 0.4)) {
                continue;
            }
            let (mesh, b) = place_car(&shape, None, xy, yaw, &ground, car_seed);
            occupied.push(probe);
            objects.push(SceneObject {
                class: ObjectClass::Car,
                box3: b,
                instance: meshes.len(),
                car: Some(CarInfo { shape, damage: None, parked }),
            });
            meshes.push(mesh);
            break;
        }
    }

    // Pedestrians on the sidewalks (a few crossing), cyclists at the road edges.
    let n_ped = rng.below(cfg.max_pedestrians + 1);
    for _ in 0..n_ped {
        for _attempt in 0..10 {
            let side = if rng.next_f64() < 0.5 { -1.0 } else { 1.0 };
            let edge = if side < 0.0 { v_right } else { v_left };
            let crossing = rng.next_f64() < 0.15;
            let v = if crossing { rng.uniform(v_right, v_left) } else { edge + side * rng.uniform(0.5, 2.0) };
            let u = rng.uniform(-20.0, 50.0);
            let xy = road.xy(u, v);
            let yaw = if crossing {
                road.dir + std::f64::consts::FRAC_PI_2 * side
            } else {
                road.dir + if rng.next_f64() < 0.5 { 0.0 } else { std::f64::consts::PI } + rng.uniform(-0.3, 0.3)
            };
            let probe = Box3::new([xy[0], xy[1], 0.0], [0.8, 0.8, 1.7], yaw);
            if occupied.iter().any(|o| bev_overlap(o, &probe, 0.2)) {
                continue;
            }
            let mut m = clutter::pedestrian(rng.uniform(1.5, 1.95), &mut rng);
            let on_sidewalk = !crossing && !cross.is_some_and(|x| x.meets(u, u, 0.0));
            let z = ground.height(xy[0], xy[1]).0 + if on_sidewalk { 0.12 } else { 0.0 };
            let b = label_box_of(&m, xy, yaw, z);
            m.place(yaw, [xy[0], xy[1], z]);
            occupied.push(probe);
            objects.push(SceneObject { class: ObjectClass::Pedestrian, box3: b, instance: meshes.len(), car: None });
            meshes.push(m);
            break;
        }
    }
    let n_cyc = rng.below(cfg.max_cyclists + 1);
    for _ in 0..n_cyc {
        for _attempt in 0..10 {
            let right = rng.next_f64() < 0.6;
            let v = if right { v_right + park_r + 0.8 } else { v_left - park_l - 0.8 };
            let u = rng.uniform(-25.0, 60.0);
            let xy = road.xy(u, v + rng.uniform(-0.2, 0.2));
            let yaw = road.dir + if right { 0.0 } else { std::f64::consts::PI };
            let probe = Box3::new([xy[0], xy[1], 0.0], [1.9, 0.8, 1.7], yaw);
            if occupied.iter().any(|o| bev_overlap(o, &probe, 0.3)) {
                continue;
            }
            let mut m = clutter::cyclist(rng.uniform(1.6, 1.9), &mut rng);
            let z = ground.height(xy[0], xy[1]).0;
            let b = label_box_of(&m, xy, yaw, z);
            m.place(yaw, [xy[0], xy[1], z]);
            occupied.push(probe);
            objects.push(SceneObject { class: ObjectClass::Cyclist, box3: b, instance: meshes.len(), car: None });
            meshes.push(m);
            break;
        }
    }
    Scene { world: World::new(Some(ground), meshes), objects }
}

/// A CrashD category: car kind, damage kind and severity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct CrashCategory {
    /// Rare (`unusual`) or normal cars.
    pub rare: bool,
    /// Linear or t-bone.
    pub kind: DamageKind,
    /// Light, moderate, hard.
    pub severity: Severity,
}

impl CrashCategory {
    /// The 12 damaged categories, in CrashD's order (normal before rare, linear before t-bone, light to hard).
    #[must_use]
    pub fn all() -> Vec<Self> {
        let mut v = Vec::with_capacity(12);
        for rare in [false, true] {
            for kind in [DamageKind::Linear, DamageKind::TBone] {
                for severity in [Severity::Light, Severity::Moderate, Severity::Hard] {
                    v.push(Self { rare, kind, severity });
                }
            }
        }
        v
    }
}

/// A CrashD scene: the damaged version and its clean twin (same cars, same places, same sensor seed).
#[derive(Debug, Clone)]
pub struct CrashPair {
    /// Damaged cars.
    pub damaged: Scene,
    /// The same cars repaired.
    pub clean: Scene,
}

/// An empty lot with 1-5 cars of `category`, 10-40 m away in the front 180 degrees, each with its damaged
/// face towards the sensor (the hit direction within 35 degrees of the ray to the sensor).
#[must_use]
pub fn crash_pair(seed: u64, category: CrashCategory) -> CrashPair {
    let mut rng = noise::stream(seed, noise::salt("crashd-lot"));
    let ground = Ground {
        z0_m: -KITTI_MOUNT_HEIGHT_M,
        slope: [rng.uniform(-0.005, 0.005), rng.uniform(-0.005, 0.005)],
        bump_m: rng.uniform(0.0, 0.015),
        bump_wavelength_m: 6.0,
        rough_m: 0.004,
        seed: rng.next_u64(),
        style: GroundStyle::Lot { asphalt_albedo: rng.uniform(0.15, 0.3) as f32, bay_m: 2.6 },
    };
    let n = 1 + rng.below(5);
    // CrashD's protocol: 25 angular slots over the front half, at most one car per slot.
    let mut slots: Vec<usize> = (0..25).collect();
    rng.shuffle(&mut slots);
    let mut damaged_meshes = Vec::new();
    let mut clean_meshes = Vec::new();
    let mut objects_d = Vec::new();
    let mut objects_c = Vec::new();
    let mut occupied = vec![ego_box()];
    for &slot in slots.iter().take(n) {
        for _attempt in 0..15 {
            let model = if category.rare {
                CarModel::crashd_rare(rng.below(CarModel::CRASHD_RARE_TOTAL))
            } else {
                CarModel::NORMAL[rng.below(5)]
            };
            let shape = CarShape::random(model, &mut rng);
            let damage = Damage::random(category.kind, category.severity, category.rare, &mut rng);
            let az = (-90.0 + (slot as f64 + rng.uniform(0.15, 0.85)) * 7.2).to_radians();
            let dist = rng.uniform(10.0, 40.0);
            let xy = [dist * az.cos(), dist * az.sin()];
            let to_sensor = (-xy[1]).atan2(-xy[0]);
            let h = damage.hit_from();
            let yaw = to_sensor + rng.uniform(-35f64, 35.0).to_radians() - h[1].atan2(h[0]);
            let car_seed = rng.next_u64();
            let probe = Box3::new([xy[0], xy[1], 0.0], [shape.length, shape.width, 1.5], yaw);
            if occupied.iter().any(|o| bev_overlap(o, &probe, 0.5)) {
                continue;
            }
            let (mesh_d, b) = place_car(&shape, Some(&damage), xy, yaw, &ground, car_seed);
            let (mesh_c, b_c) = place_car(&shape, None, xy, yaw, &ground, car_seed);
            debug_assert_eq!(b, b_c);
            occupied.push(probe);
            let obj = |damage: Option<Damage>, instance| SceneObject {
                class: ObjectClass::Car,
                box3: b,
                instance,
                car: Some(CarInfo { shape: shape.clone(), damage, parked: true }),
            };
            objects_d.push(obj(Some(damage), damaged_meshes.len()));
            objects_c.push(obj(None, clean_meshes.len()));
            damaged_meshes.push(mesh_d);
            clean_meshes.push(mesh_c);
            break;
        }
    }
    // The clean twin reuses the instance order, so per-ray streams and instance ids line up.
    let clean_instances: Vec<Instance> = clean_meshes.into_iter().map(Instance::new).collect();
    let damaged_instances: Vec<Instance> = damaged_meshes.into_iter().map(Instance::new).collect();
    CrashPair {
        damaged: Scene { world: World::from_instances(Some(ground.clone()), damaged_instances), objects: objects_d },
        clean: Scene { world: World::from_instances(Some(ground), clean_instances), objects: objects_c },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    #[test]
    fn overlap_test_matches_geometry() {
        let a = Box3::new([0.0, 0.0, 0.0], [4.0, 2.0, 1.5], 0.0);
        assert!(bev_overlap(&a, &Box3::new([3.5, 0.0, 0.0], [4.0, 2.0, 1.5], 0.0), 0.0));
        assert!(!bev_overlap(&a, &Box3::new([4.5, 0.0, 0.0], [4.0, 2.0, 1.5], 0.0), 0.0));
        assert!(bev_overlap(&a, &Box3::new([4.5, 0.0, 0.0], [4.0, 2.0, 1.5], 0.0), 0.3));
        // Rotated: a diamond near the corner.
        assert!(!bev_overlap(&a, &Box3::new([3.3, 2.3, 0.0], [1.0, 1.0, 1.5], 0.785), 0.0));
    }

    #[test]
    fn street_scenes_are_valid() {
        for seed in 0..6 {
            let s = street_scene(seed, &StreetConfig::default());
            let cars: Vec<&SceneObject> = s.objects.iter().filter(|o| o.class == ObjectClass::Car).collect();
            assert!(cars.len() <= 15);
            for (i, a) in cars.iter().enumerate() {
                for b in &cars[i + 1..] {
                    assert!(!bev_overlap(&a.box3, &b.box3, 0.0), "seed {seed}: cars overlap");
                }
                assert!(!bev_overlap(&a.box3, &ego_box(), 0.0));
                // The label box holds the car's whole body (mirrors aside).
                let mesh = &s.world.instances()[a.instance].mesh;
                let outside = mesh
                    .vertices
                    .iter()
                    .filter(|v| {
                        let p = Point3::new(f64::from(v[0]), f64::from(v[1]), f64::from(v[2]));
                        !a.box3.contains(&p, 0.02)
                    })
                    .count();
                assert!(outside <= 16, "seed {seed}: {outside} vertices outside the label box");
            }
        }
    }

    /// Cars in the camera's field of view, seen at every relative rotation: each of 12 bins gets at least 1.5 % of
    /// them (the paper's fields are learned per bin; a bin with no car gets no field), and the eight bins away
    /// from end-on views (seen from behind or ahead) hold at least a fifth. Most cars still go along the road, as
    /// in KITTI. Measured: [17, 20, 11, 29, 32, 138, 158, 15, 34, 31, 38, 136] over 160 scenes.
    #[test]
    fn street_cars_face_the_sensor_at_every_relative_rotation() {
        let bins = vfield_geom::Bins::relative_rotation(12);
        let mut counts = [0usize; 12];
        for seed in 0..160 {
            let s = street_scene(seed, &StreetConfig::default());
            for o in s.objects.iter().filter(|o| o.class == ObjectClass::Car) {
                let c = o.box3.center;
                if c.x > 3.0 && c.y.atan2(c.x).abs() < 40f64.to_radians() && c.x.hypot(c.y) < 60.0 {
                    counts[bins.bin_of(&o.box3, &Point3::origin(), 100)] += 1;
                }
            }
        }
        let total: usize = counts.iter().sum();
        assert!(total > 400, "{total} cars in view");
        for (g, &n) in counts.iter().enumerate() {
            assert!(n * 200 >= 3 * total, "bin {g}: {n} of {total} ({counts:?})");
        }
        let oblique: usize = [1, 2, 3, 4, 7, 8, 9, 10].iter().map(|&g| counts[g]).sum();
        assert!(oblique * 5 >= total, "{oblique} of {total} oblique ({counts:?})");
    }

    /// Cars stand clear of buildings and walls, also where a cross street cuts the frontage.
    #[test]
    fn street_cars_stand_clear_of_buildings_and_walls() {
        let mut junctions = 0;
        for seed in 0..40 {
            let s = street_scene(seed, &StreetConfig::default());
            let ground = s.world.ground.as_ref().unwrap();
            let GroundStyle::Street { dir_rad, cross, .. } = ground.style else { panic!("a street") };
            junctions += usize::from(cross.is_some());
            let (sn, cs) = dir_rad.sin_cos();
            let cars: Vec<&SceneObject> = s.objects.iter().filter(|o| o.class == ObjectClass::Car).collect();
            let objects: Vec<usize> = s.objects.iter().map(|o| o.instance).collect();
            for (i, inst) in s.world.instances().iter().enumerate() {
                let m = &inst.mesh;
                let facade = m.surfaces.iter().any(|f| f.material == Material::Facade);
                let (lo_z, hi_z) = m.vertices.iter().fold((f32::MAX, f32::MIN), |(a, b), v| (a.min(v[2]), b.max(v[2])));
                let wall = m.surfaces.iter().all(|f| f.material == Material::Concrete) && hi_z - lo_z > 0.5;
                if objects.contains(&i) || !(facade || wall) {
                    continue;
                }
                // The road-frame bounding box of the building or wall (both are placed along the road).
                let (mut lo, mut hi) = ([f64::MAX; 2], [f64::MIN; 2]);
                for v in &m.vertices {
                    let (x, y) = (f64::from(v[0]), f64::from(v[1]));
                    let r = [cs * x + sn * y, -sn * x + cs * y];
                    for k in 0..2 {
                        lo[k] = lo[k].min(r[k]);
                        hi[k] = hi[k].max(r[k]);
                    }
                }
                let (cu, cv) = (0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]));
                let center = [cs * cu - sn * cv, sn * cu + cs * cv, 0.0];
                let footprint = Box3::new(center, [hi[0] - lo[0], hi[1] - lo[1], 1.0], dir_rad);
                for car in &cars {
                    assert!(
                        !bev_overlap(&car.box3, &footprint, 0.0),
                        "seed {seed}: a car in a building or wall {:?}",
                        car.box3
                    );
                }
            }
        }
        assert!(junctions >= 10, "{junctions} junctions in 40 scenes");
    }

    #[test]
    fn waymo_streets_stand_on_the_ground_below_the_top_lidar_and_keep_the_van_clear() {
        let domain = StreetDomain::waymo();
        assert!((domain.ground_z_m + 2.184).abs() < 1e-12);
        assert_eq!(StreetDomain::kitti().ground_z_m.to_bits(), (-1.73f64).to_bits());
        let mut n_cars = 0;
        for seed in 0..4 {
            let s = street_scene_in(seed, &StreetConfig::default(), &domain);
            let ground = s.world.ground.as_ref().unwrap();
            assert!((ground.height(0.0, 0.0).0 + 2.184).abs() < 0.06, "seed {seed}");
            for o in s.objects.iter().filter(|o| o.class == ObjectClass::Car) {
                n_cars += 1;
                assert!(!bev_overlap(&o.box3, &domain.ego_footprint, 0.0), "seed {seed}: a car on the van");
                // Wheels on the ground: the box bottom is at the ground under the car.
                let bottom = o.box3.center.z - 0.5 * o.box3.size.z;
                let g = ground.height(o.box3.center.x, o.box3.center.y).0;
                assert!((bottom - g).abs() < 0.1, "seed {seed}: bottom {bottom} ground {g}");
                assert!(o.car.as_ref().is_some_and(|c| !CarModel::NORMAL[1..].contains(&c.shape.model)));
            }
        }
        assert!(n_cars > 5);
    }

    #[test]
    fn crash_pairs_share_boxes_and_face_the_sensor() {
        for (k, cat) in CrashCategory::all().into_iter().enumerate() {
            let pair = crash_pair(k as u64, cat);
            assert!(!pair.damaged.objects.is_empty() && pair.damaged.objects.len() <= 5);
            assert_eq!(pair.damaged.objects.len(), pair.clean.objects.len());
            for (d, c) in pair.damaged.objects.iter().zip(&pair.clean.objects) {
                assert_eq!(d.box3, c.box3);
                let dist = d.box3.bev_distance();
                assert!((9.0..41.0).contains(&dist), "{dist}");
                assert!(d.box3.center.x > -1.0, "front half");
                let dmg = d.car.as_ref().and_then(|c| c.damage).unwrap();
                let h = dmg.hit_from();
                let (s, co) = d.box3.yaw.sin_cos();
                let hw = [co * h[0] - s * h[1], s * h[0] + co * h[1]];
                let to_sensor = [-d.box3.center.x / dist, -d.box3.center.y / dist];
                let cos = hw[0] * to_sensor[0] + hw[1] * to_sensor[1];
                assert!(cos >= 35f64.to_radians().cos() - 1e-9, "hit direction {} deg off", cos.acos().to_degrees());
                assert_eq!(dmg.kind, cat.kind);
                assert_eq!(d.car.as_ref().unwrap().shape.model.is_rare(), cat.rare);
            }
        }
    }
}
