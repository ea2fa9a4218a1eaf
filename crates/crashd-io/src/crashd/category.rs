//! CrashD class-folder names (`21_linear_unusual_hard`, `clean_ex21`) <-> [`CrashdCategory`]: the one place that
//! spells the folder tokens, for the reader (parsing) and the writer (naming).

use crate::twin::{CarKind, CrashdCategory, Damage, Intensity};

impl CarKind {
    fn token(self) -> &'static str {
        match self {
            Self::Normal => "normal",
            Self::Rare => "unusual",
        }
    }
}

impl Damage {
    fn token(self) -> &'static str {
        match self {
            Self::Clean => "clean",
            Self::Linear => "linear",
            Self::TBone => "tbone",
            Self::Unknown => "unknown",
        }
    }
}

impl Intensity {
    fn token(self) -> &'static str {
        match self {
            Self::Light => "light",
            Self::Moderate => "moderate",
            Self::Hard => "hard",
        }
    }
}

impl CrashdCategory {
    /// A damaged class, e.g. `damaged(21, Rare, Linear, Hard)` is folder `21_linear_unusual_hard`.
    #[must_use]
    pub fn damaged(number: u32, car: CarKind, damage: Damage, intensity: Intensity) -> Self {
        let folder = format!("{number:02}_{}_{}_{}", damage.token(), car.token(), intensity.token());
        Self { folder, number: Some(number), car: Some(car), damage, intensity: Some(intensity) }
    }

    /// The repaired twin of a damaged class: folder `clean_ex<number>` (car kind and intensity carried over, so
    /// results can be grouped by the twin's class).
    #[must_use]
    pub fn clean_twin(&self) -> Self {
        let n = self.number.unwrap_or(0);
        Self {
            folder: format!("clean_ex{n:02}"),
            number: Some(n),
            car: self.car,
            damage: Damage::Clean,
            intensity: self.intensity,
        }
    }

    /// The category of a class folder whose name is not a CrashD class: [`Damage::Unknown`], no number, kind or
    /// intensity (never taken for a clean folder, never twinned).
    #[must_use]
    pub fn unknown(folder: &str) -> Self {
        Self { folder: folder.to_string(), number: None, car: None, damage: Damage::Unknown, intensity: None }
    }

    /// Parses a class folder name: `NN_<linear|tbone>_<normal|unusual>_<light|moderate|hard>` (tokens in any
    /// order; `t-bone`, `t_bone`, `rare` and `mod` accepted) or `clean_ex<NN>` (also `clean_ex_NN` and
    /// `clean_ex-NN`, optionally followed by the same tokens). `None` for a name that is neither; the reader makes
    /// that [`Self::unknown`].
    #[must_use]
    pub fn parse(folder: &str) -> Option<Self> {
        let lower = folder.to_ascii_lowercase();
        let (clean_number, rest) = if let Some(r) = lower.strip_prefix("clean_ex") {
            let r = r.trim_start_matches(['_', '-']);
            let digits: String = r.chars().take_while(char::is_ascii_digit).collect();
            let tail = r[digits.len()..].trim_start_matches(['_', '-']).to_string();
            (Some(digits.parse::<u32>().ok()), tail)
        } else {
            (None, lower.clone())
        };
        let norm = rest.replace("t-bone", "tbone").replace("t_bone", "tbone");
        let (mut number, mut car, mut damage, mut intensity) = (None, None, None, None);
        for (i, tok) in norm.split(['_', '-']).filter(|t| !t.is_empty()).enumerate() {
            match tok {
                "linear" => damage = Some(Damage::Linear),
                "tbone" => damage = Some(Damage::TBone),
                "clean" => damage = Some(Damage::Clean),
                "normal" => car = Some(CarKind::Normal),
                "unusual" | "rare" => car = Some(CarKind::Rare),
                "light" => intensity = Some(Intensity::Light),
                "moderate" | "mod" => intensity = Some(Intensity::Moderate),
                "hard" => intensity = Some(Intensity::Hard),
                t if i == 0 && t.chars().all(|c| c.is_ascii_digit()) => number = t.parse().ok(),
                _ => return None,
            }
        }
        match clean_number {
            Some(n) => Some(Self { folder: folder.to_string(), number: n, car, damage: Damage::Clean, intensity }),
            None => {
                let damage = damage?;
                // A damaged class needs all three facets; a folder that only says "clean" needs none.
                if damage != Damage::Clean && (car.is_none() || intensity.is_none()) {
                    return None;
                }
                Some(Self { folder: folder.to_string(), number, car, damage, intensity })
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn folder_names() {
        let c = CrashdCategory::parse("21_linear_unusual_hard").unwrap();
        assert_eq!(
            (c.number, c.car, c.damage, c.intensity),
            (Some(21), Some(CarKind::Rare), Damage::Linear, Some(Intensity::Hard))
        );
        assert_eq!(c.group(), "rare crash");
        let t = CrashdCategory::parse("03_t-bone_normal_moderate").unwrap();
        assert_eq!((t.damage, t.car), (Damage::TBone, Some(CarKind::Normal)));
        let k = CrashdCategory::parse("clean_ex21").unwrap();
        assert_eq!((k.number, k.damage), (Some(21), Damage::Clean));
        assert!(CrashdCategory::parse("training").is_none());
        assert!(CrashdCategory::parse("21_linear").is_none());
        let made = CrashdCategory::damaged(7, CarKind::Normal, Damage::TBone, Intensity::Light);
        assert_eq!(made.folder, "07_tbone_normal_light");
        assert_eq!(CrashdCategory::parse(&made.folder).unwrap(), made);
        assert_eq!(made.clean_twin().folder, "clean_ex07");
    }

    #[test]
    fn clean_twin_numbers_with_separators() {
        for name in ["clean_ex21", "clean_ex_21", "clean_ex-21", "Clean_Ex_021"] {
            let c = CrashdCategory::parse(name).unwrap();
            assert_eq!((c.number, c.damage, c.folder.as_str()), (Some(21), Damage::Clean, name), "{name}");
        }
        let tail = CrashdCategory::parse("clean_ex_21_unusual").unwrap();
        assert_eq!((tail.number, tail.car), (Some(21), Some(CarKind::Rare)));
        // a clean folder without a number stays clean, with none
        assert_eq!(CrashdCategory::parse("clean_ex").unwrap().number, None);
    }

    #[test]
    fn unknown_is_never_clean() {
        for name in ["training", "scenes_2021", "21_linear", "clean_ex21_foo"] {
            assert!(CrashdCategory::parse(name).is_none(), "{name}");
        }
        let u = CrashdCategory::unknown("scenes_2021");
        assert_eq!((u.damage, u.number, u.group().as_str()), (Damage::Unknown, None, "unknown"));
        assert_ne!(u.damage, Damage::Clean);
    }
}
