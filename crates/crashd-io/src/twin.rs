//! Frames that come in damaged / clean pairs (CrashD, the simulator's CrashD layout): the category of a frame's
//! car (kind, damage, intensity) and the index of its twin. Plain data held by the generic [`crate::FrameMeta`],
//! so that `frame` needs no dataset reader; `crashd` parses folder names into it and fills it in.

/// Car kind: the paper's *normal* or *rare* (CrashD folders say `unusual`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
pub enum CarKind {
    /// Common cars.
    Normal,
    /// Old, tiny and sports cars (`unusual` in folder names).
    Rare,
}

/// Damage type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
pub enum Damage {
    /// Undamaged (the repaired twin).
    Clean,
    /// Frontal or rear impact.
    Linear,
    /// Lateral impact.
    TBone,
    /// A class folder whose name is not a CrashD class (the reader warns about it): neither clean nor damaged,
    /// and never twinned.
    Unknown,
}

/// Damage intensity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
pub enum Intensity {
    /// `light`
    Light,
    /// `moderate`
    Moderate,
    /// `hard`
    Hard,
}

/// The category of a CrashD class folder.
#[derive(Debug, Clone, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub struct CrashdCategory {
    /// The folder name, verbatim.
    pub folder: String,
    /// Leading class number (`21` in `21_linear_unusual_hard`, `21` in `clean_ex21`), when the name has one.
    pub number: Option<u32>,
    /// Car kind; for a `clean_ex` folder, inherited from its damaged twin folder when known.
    pub car: Option<CarKind>,
    /// Damage.
    pub damage: Damage,
    /// Intensity (of the twin, for clean folders, when known).
    pub intensity: Option<Intensity>,
}

/// What a frame of a twinned dataset knows about its place in it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CrashdFrameInfo {
    /// The class folder's category.
    pub category: CrashdCategory,
    /// Index, in the same [`crate::FrameSource`] as this frame, of the frame with the same id in the twin folder.
    pub twin: Option<usize>,
}

impl CrashdCategory {
    /// The paper's coarse group: `normal clean`, `normal crash`, `rare clean`, `rare crash` (`unknown` kind when
    /// not known); `unknown` for a folder that is not a CrashD class.
    #[must_use]
    pub fn group(&self) -> String {
        if self.damage == Damage::Unknown {
            return "unknown".to_string();
        }
        let kind = match self.car {
            Some(CarKind::Normal) => "normal",
            Some(CarKind::Rare) => "rare",
            None => "unknown",
        };
        let dmg = if self.damage == Damage::Clean { "clean" } else { "crash" };
        format!("{kind} {dmg}")
    }
}
