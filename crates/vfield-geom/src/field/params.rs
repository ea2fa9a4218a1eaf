//! What decides how a field is laid out and applied: [`FieldParams`] (the paper's defaults), the [`Variant`]s of
//! its ablation, the [`Aggregation`] of neighbour vectors, and [`FieldError`]; plain data every other part reads.

/// How the `k` projected neighbour vectors of a point are combined.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "kebab-case"))]
pub enum Aggregation {
    /// Only the nearest root (`k` is treated as 1).
    Nearest,
    /// `m = sum_j r_j`.
    Sum,
    /// `m = sum_j r_j / k`.
    Average,
    /// The paper's literal formula, `m = sum_j d_j r_j / k`, `d_j` in metres of the `B_o` frame. The weight grows
    /// with distance, and since the nearest root is at most `sqrt(3) t / 2 = 0.17 m` away for `t = 0.2` (the
    /// second and third at most ~0.33 m) it also shrinks the displacement to a fraction of the vector.
    DistanceLiteral,
    /// Normalised inverse-distance weights, `w_j = (1 / d_j) / sum_l (1 / d_l)`: a smooth interpolation
    /// between neighbouring roots that keeps the vectors' magnitude.
    InverseDistance,
}

impl Aggregation {
    /// All modes, for ablations.
    pub const ALL: [Self; 5] = [Self::Nearest, Self::Sum, Self::Average, Self::DistanceLiteral, Self::InverseDistance];

    /// The name used in configs and reports.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Nearest => "nearest",
            Self::Sum => "sum",
            Self::Average => "average",
            Self::DistanceLiteral => "distance-literal",
            Self::InverseDistance => "inverse-distance",
        }
    }

    /// Parses [`Self::name`]. `distance` names exactly one formula, the inverse-distance weighting (the default):
    /// the printed formula, `distance-literal`, measured far worse (docs/METHOD.md, "Aggregation").
    #[must_use]
    pub fn from_name(s: &str) -> Option<Self> {
        Some(match s {
            "nearest" => Self::Nearest,
            "sum" => Self::Sum,
            "average" => Self::Average,
            "distance-literal" => Self::DistanceLiteral,
            "inverse-distance" | "distance" => Self::InverseDistance,
            _ => return None,
        })
    }
}

/// The deformation variants of the paper's Table 5 (ablation on the constraints).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "kebab-case"))]
pub enum Variant {
    /// All constraints (ray, k = 2 distance smoothing, eps), but the field is random, not learned.
    NoLearn,
    /// Learned, without ray projection and without smoothing (k = 1); eps still bounds the vectors.
    Unleash,
    /// Learned, ray projection only (k = 1, nearest root).
    Ray,
    /// Learned, ray projection and k = 2 distance smoothing: 3D-VField.
    Full,
}

impl Variant {
    /// Whether fields of this variant are optimised against the detector.
    #[must_use]
    pub fn learns(self) -> bool {
        !matches!(self, Self::NoLearn)
    }

    /// The name used in configs and reports.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::NoLearn => "no-learn",
            Self::Unleash => "unleash",
            Self::Ray => "ray",
            Self::Full => "full",
        }
    }

    /// All variants, in Table 5's order.
    pub const ALL: [Self; 4] = [Self::NoLearn, Self::Unleash, Self::Ray, Self::Full];

    /// Parses [`Self::name`].
    #[must_use]
    pub fn from_name(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|v| v.name() == s)
    }
}

/// Which way along its view ray a point may move. With the ray constraint a point slides by `clip(v . u) u`; without
/// it, the displacement's component along the ray is clipped the same way and the rest of it kept. `Both` is the
/// paper's field. The one-sided kinds are a diagnostic this project adds (docs/METHOD.md, "One-sided slides"):
/// `Away` only dents (a point can move deeper into its car, never nearer the sensor), `Toward` only bulges.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "kebab-case"))]
pub enum Slide {
    /// Either way (the paper's).
    #[default]
    Both,
    /// Only away from the sensor (`v . u >= 0`).
    Away,
    /// Only towards the sensor (`v . u <= 0`).
    Toward,
}

impl Slide {
    /// All kinds.
    pub const ALL: [Self; 3] = [Self::Both, Self::Away, Self::Toward];

    /// The names of [`Self::ALL`] for an error message ("both, away or toward").
    pub const CHOICES: &'static str = "both, away or toward";

    /// The name used in configs and bank metadata.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Both => "both",
            Self::Away => "away",
            Self::Toward => "toward",
        }
    }

    /// Parses [`Self::name`].
    #[must_use]
    pub fn from_name(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|v| v.name() == s)
    }

    /// Whether a displacement whose component along the ray is `dot` keeps that component (a zero one is kept:
    /// a field that starts at zero can still learn either way its side allows).
    #[inline]
    #[must_use]
    pub fn passes(self, dot: f64) -> bool {
        match self {
            Self::Both => true,
            Self::Away => dot >= 0.0,
            Self::Toward => dot <= 0.0,
        }
    }
}

/// Everything that decides how a field is laid out and applied. Defaults are the paper's (Sec. 4 and supp.):
/// `t = 0.20 m`, `B_o = 4.6 x 1.8 x 1.6 m` (23 x 9 x 8 = 1656 roots), `eps = 0.30 m`, `k = 2`, ray constraint on.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct FieldParams {
    /// Lattice step, metres.
    pub t: f64,
    /// The default box `B_o` as `(l, w, h)`, metres.
    pub default_box: [f64; 3],
    /// Bound on the vectors (`|v|_inf <= eps`) and, with [`Self::clamp`], on each point's displacement
    /// (`|m|_2 <= eps`), metres.
    pub eps: f64,
    /// Neighbouring roots per point.
    pub k: usize,
    /// How neighbours are combined.
    pub aggregation: Aggregation,
    /// Project vectors on the view ray (sensor-aware deformation).
    pub ray_constraint: bool,
    /// Points within this margin outside the box are moved too (0 = the box itself).
    pub box_margin: f64,
    /// Rescale a point's displacement to `|m|_2 <= eps` after aggregation (the SPEC's second bound; the paper
    /// bounds only the vectors). Off, `sum` aggregation or an unprojected field can move a point up to
    /// `k sqrt(3) eps`.
    pub clamp: bool,
    /// Which way along the ray points may move ([`Slide::Both`], the paper's, unless a diagnostic asks).
    #[cfg_attr(feature = "serde", serde(default))]
    pub slide: Slide,
}

impl Default for FieldParams {
    fn default() -> Self {
        Self {
            t: 0.20,
            default_box: [4.6, 1.8, 1.6],
            eps: 0.30,
            k: 2,
            aggregation: Aggregation::InverseDistance,
            ray_constraint: true,
            box_margin: 0.0,
            clamp: true,
            slide: Slide::Both,
        }
    }
}

impl FieldParams {
    /// The parameters of one of the paper's Table 5 variants, keeping `t`, `B_o` and `eps` of `self`.
    #[must_use]
    pub fn with_variant(mut self, v: Variant) -> Self {
        match v {
            Variant::NoLearn | Variant::Full => {
                let d = Self::default();
                self.k = d.k;
                self.aggregation = d.aggregation;
                self.ray_constraint = true;
            }
            Variant::Ray => {
                self.k = 1;
                self.aggregation = Aggregation::Nearest;
                self.ray_constraint = true;
            }
            Variant::Unleash => {
                self.k = 1;
                self.aggregation = Aggregation::Nearest;
                self.ray_constraint = false;
            }
        }
        self
    }

    /// The effective number of neighbours (1 for [`Aggregation::Nearest`]).
    #[must_use]
    pub fn effective_k(&self) -> usize {
        if self.aggregation == Aggregation::Nearest { 1 } else { self.k.max(1) }
    }
}

/// Why a field or lattice cannot be built or used.
#[derive(Debug, Clone, PartialEq)]
pub enum FieldError {
    /// `t` or a box side is not finite and positive.
    BadLattice { t: f64, default_box: [f64; 3] },
    /// The lattice would have more roots than `u32` indices allow.
    TooManyRoots(usize),
    /// A field's vector count does not match the lattice.
    LengthMismatch { vectors: usize, roots: usize },
    /// The kd-tree could not be built.
    Index(String),
}

impl std::fmt::Display for FieldError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::BadLattice { t, default_box } => {
                write!(f, "bad lattice: step t = {t} m over default box {default_box:?} m")
            }
            Self::TooManyRoots(n) => write!(f, "lattice with {n} roots is too large"),
            Self::LengthMismatch { vectors, roots } => {
                write!(f, "field has {vectors} vectors but the lattice has {roots} roots")
            }
            Self::Index(e) => write!(f, "cannot build the root index: {e}"),
        }
    }
}
impl std::error::Error for FieldError {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn variants_presets() {
        let d = FieldParams::default();
        assert_eq!(d.with_variant(Variant::Ray).effective_k(), 1);
        assert!(!d.with_variant(Variant::Unleash).ray_constraint);
        assert!(d.with_variant(Variant::Full).ray_constraint);
        assert!(!Variant::NoLearn.learns());
        for a in Aggregation::ALL {
            assert_eq!(Aggregation::from_name(a.name()), Some(a));
        }
        // `distance` is one formula: the default, inverse-distance weighting.
        assert_eq!(Aggregation::from_name("distance"), Some(Aggregation::InverseDistance));
        for v in Slide::ALL {
            assert_eq!(Slide::from_name(v.name()), Some(v));
        }
        assert_eq!(Slide::from_name("out"), None);
        let names: Vec<&str> = Slide::ALL.iter().map(|v| v.name()).collect();
        assert_eq!(Slide::CHOICES, format!("{} or {}", names[..names.len() - 1].join(", "), names[names.len() - 1]));
        assert_eq!(d.slide, Slide::Both);
        assert!(Slide::Away.passes(0.0) && Slide::Toward.passes(0.0));
        assert!(!Slide::Away.passes(-1e-9) && !Slide::Toward.passes(1e-9));
        assert_eq!(FieldParams::default().aggregation, Aggregation::InverseDistance);
    }
}
