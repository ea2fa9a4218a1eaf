//! Dataset inspection for `vfield inspect`: loads every frame (in parallel), summarises points, objects, CrashD
//! categories, twins and totals (against the published size of CrashD), and collects every problem with the file
//! it is about.

use std::collections::{BTreeMap, BTreeSet};

use rayon::prelude::*;

use crate::crashd::{CarKind, CrashdCategory, Damage, Intensity};
use crate::layout::Opened;
use crate::{FrameSource, IoError};

/// Scenes of the published CrashD (its site), over both downloads.
pub const CRASHD_PUBLISHED_SCENES: usize = 15_340;
/// Cars of the published CrashD (its site), over both downloads.
pub const CRASHD_PUBLISHED_CARS: usize = 46_936;
/// Damaged classes of CrashD: 2 car kinds x {linear, t-bone} x {light, moderate, hard}.
pub const CRASHD_DAMAGED_CLASSES: usize = 12;

/// One frame of the report.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FrameSummary {
    /// Frame id.
    pub id: String,
    /// Number of points.
    pub points: usize,
    /// Objects per class name.
    pub objects: BTreeMap<String, usize>,
    /// CrashD class folder.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub folder: Option<String>,
    /// CrashD: `folder/id` of the twin frame.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub twin: Option<String>,
}

/// A file that failed.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Problem {
    /// The file.
    pub file: String,
    /// The error, with its place in the file.
    pub error: String,
}

/// A non-fatal finding.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Warning {
    /// The frame (CrashD: `folder/id`), the class folder for a finding about a whole folder, `crashd` for one
    /// about the whole dataset, or the file or folder a completeness finding is about (the manifest, the root).
    pub frame: String,
    /// What was found.
    pub warning: String,
}

/// Per CrashD class folder.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CategorySummary {
    /// Folder name.
    pub folder: String,
    /// `normal clean`, `rare crash`...
    pub group: String,
    /// Frames loaded.
    pub frames: usize,
    /// Cars.
    pub cars: usize,
    /// Frames linked to a twin.
    pub with_twin: usize,
}

/// The size of a CrashD set, beside the published one.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct CrashdTotals {
    /// Scenes (frames) that loaded, over all class folders.
    pub scenes: usize,
    /// Of which in damaged class folders.
    pub damaged_scenes: usize,
    /// Of which in clean (`clean_ex***`) folders.
    pub clean_scenes: usize,
    /// Cars (objects) in the scenes that loaded.
    pub cars: usize,
    /// Damaged classes (car kind x damage x intensity) with at least one scene, of [`CRASHD_DAMAGED_CLASSES`].
    pub damaged_classes: usize,
    /// The whole set is there: both downloads (damaged and clean scenes), all damaged classes, and a clean folder
    /// of the same number for every numbered damaged one.
    pub whole_set: bool,
    /// [`CRASHD_PUBLISHED_SCENES`].
    pub published_scenes: usize,
    /// [`CRASHD_PUBLISHED_CARS`].
    pub published_cars: usize,
    /// Whether the scenes and cars equal the published figures; `None` unless [`Self::whole_set`].
    pub matches_published: Option<bool>,
}

impl CrashdTotals {
    /// Totals of the CrashD categories of the frames that loaded, with `(category, cars)` per frame.
    fn of<'a>(frames: impl Iterator<Item = (&'a CrashdCategory, usize)>) -> Self {
        let mut t = Self {
            scenes: 0,
            damaged_scenes: 0,
            clean_scenes: 0,
            cars: 0,
            damaged_classes: 0,
            whole_set: false,
            published_scenes: CRASHD_PUBLISHED_SCENES,
            published_cars: CRASHD_PUBLISHED_CARS,
            matches_published: None,
        };
        let mut classes: BTreeSet<(CarKind, Damage, Intensity)> = BTreeSet::new();
        let (mut damaged_numbers, mut clean_numbers) = (BTreeSet::new(), BTreeSet::new());
        let mut unnumbered_damaged = false;
        for (c, cars) in frames {
            t.scenes += 1;
            t.cars += cars;
            match c.damage {
                Damage::Clean => {
                    t.clean_scenes += 1;
                    if let Some(n) = c.number {
                        clean_numbers.insert(n);
                    }
                }
                Damage::Linear | Damage::TBone => {
                    t.damaged_scenes += 1;
                    if let (Some(car), Some(int)) = (c.car, c.intensity) {
                        classes.insert((car, c.damage, int));
                    }
                    match c.number {
                        Some(n) => {
                            damaged_numbers.insert(n);
                        }
                        None => unnumbered_damaged = true,
                    }
                }
                Damage::Unknown => {}
            }
        }
        t.damaged_classes = classes.len();
        t.whole_set = t.damaged_scenes > 0
            && t.clean_scenes > 0
            && t.damaged_classes == CRASHD_DAMAGED_CLASSES
            && !unnumbered_damaged
            && damaged_numbers.is_subset(&clean_numbers);
        t.matches_published = t.whole_set.then_some(t.scenes == t.published_scenes && t.cars == t.published_cars);
        t
    }

    /// One line for a text report, e.g. `crashd totals: 15340 scenes (7670 damaged, 7670 clean), 46936 cars;
    /// published: 15340 scenes, 46936 cars: match`.
    #[must_use]
    pub fn summary(&self) -> String {
        let found = format!(
            "crashd totals: {} scenes ({} damaged, {} clean), {} cars",
            self.scenes, self.damaged_scenes, self.clean_scenes, self.cars
        );
        let published = format!("published: {} scenes, {} cars", self.published_scenes, self.published_cars);
        match self.matches_published {
            Some(true) => format!("{found}; {published}: match"),
            Some(false) => format!("{found}; {published}: differ (files missing or unreadable?)"),
            None => format!(
                "{found}; not the whole set ({} of {CRASHD_DAMAGED_CLASSES} damaged classes{}), so not compared \
                 with the {published}",
                self.damaged_classes,
                if self.clean_scenes == 0 || self.damaged_scenes == 0 { ", one download only" } else { "" }
            ),
        }
    }
}

/// The whole report; serialises to the `--json` object.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct InspectReport {
    /// `kitti`, `crashd` or `waymo-kitti`.
    pub layout: crate::layout::Layout,
    /// Frames that loaded, in index order.
    pub frames: Vec<FrameSummary>,
    /// Files that failed.
    pub problems: Vec<Problem>,
    /// Non-fatal findings.
    pub warnings: Vec<Warning>,
    /// CrashD categories (empty for other layouts).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub categories: Vec<CategorySummary>,
    /// CrashD: the totals beside the published ones (`None` for other layouts).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub crashd_totals: Option<CrashdTotals>,
}

impl InspectReport {
    /// `(min, median, max)` points per frame over the frames that loaded (lower median for an even count).
    #[must_use]
    pub fn points_stats(&self) -> Option<(usize, usize, usize)> {
        let mut v: Vec<usize> = self.frames.iter().map(|f| f.points).collect();
        v.sort_unstable();
        Some((*v.first()?, v[(v.len() - 1) / 2], *v.last()?))
    }

    /// Objects per class over all frames.
    #[must_use]
    pub fn objects_per_class(&self) -> BTreeMap<String, usize> {
        let mut m = BTreeMap::new();
        for f in &self.frames {
            for (k, n) in &f.objects {
                *m.entry(k.clone()).or_insert(0) += n;
            }
        }
        m
    }
}

fn problem(e: &IoError) -> Problem {
    Problem { file: e.path().display().to_string(), error: e.to_string() }
}

/// Loads every frame of an opened source and summarises it. `on_frame` is called once per frame (from worker
/// threads) so a caller can drive a progress bar.
#[must_use]
pub fn inspect(opened: Opened, on_frame: &(dyn Fn() + Sync)) -> InspectReport {
    let src: &dyn FrameSource = opened.source.as_ref();
    let folder_of = opened.folder_of.as_ref();
    let name = |i: usize| {
        let id = src.id(i).unwrap_or_default();
        match folder_of.and_then(|f| f.get(i)) {
            Some(folder) => format!("{folder}/{id}"),
            None => id,
        }
    };
    let results: Vec<_> = (0..src.len())
        .into_par_iter()
        .map(|i| {
            let r = src.load(i).map(|f| {
                let mut objects = BTreeMap::new();
                for o in &f.objects {
                    *objects.entry(o.class_name.clone()).or_insert(0) += 1;
                }
                let crashd = f.meta.crashd.as_ref();
                let twin = crashd.and_then(|c| c.twin).map(name);
                let summary = FrameSummary {
                    id: f.id.clone(),
                    points: f.points.len(),
                    objects,
                    folder: crashd.map(|c| c.category.folder.clone()),
                    twin,
                };
                let category = crashd.map(|c| c.category.clone());
                (summary, f.meta.warnings, category)
            });
            on_frame();
            r
        })
        .collect();
    let mut report = InspectReport {
        layout: opened.layout,
        frames: Vec::new(),
        problems: opened.problems.iter().map(problem).collect(),
        warnings: opened.warnings.clone(),
        categories: Vec::new(),
        crashd_totals: None,
    };
    let mut cats: BTreeMap<String, CategorySummary> = BTreeMap::new();
    let mut per_frame: Vec<(CrashdCategory, usize)> = Vec::new();
    for (i, r) in results.into_iter().enumerate() {
        match r {
            Ok((s, warnings, category)) => {
                report.warnings.extend(warnings.into_iter().map(|w| Warning { frame: name(i), warning: w }));
                if let (Some(folder), Some(category)) = (&s.folder, category) {
                    let c = cats.entry(folder.clone()).or_insert_with(|| CategorySummary {
                        folder: folder.clone(),
                        group: category.group(),
                        frames: 0,
                        cars: 0,
                        with_twin: 0,
                    });
                    per_frame.push((category, s.objects.values().sum()));
                    c.frames += 1;
                    c.cars += s.objects.values().sum::<usize>();
                    c.with_twin += usize::from(s.twin.is_some());
                }
                report.frames.push(s);
            }
            Err(e) => {
                // one failure per file: a broken info pickle fails every frame of its folder
                let p = problem(&e);
                if !report.problems.iter().any(|q| q.file == p.file) {
                    report.problems.push(p);
                }
            }
        }
    }
    report.categories = cats.into_values().collect();
    if opened.layout == crate::layout::Layout::Crashd {
        let totals = CrashdTotals::of(per_frame.iter().map(|(c, n)| (c, *n)));
        if totals.matches_published == Some(false) {
            report.warnings.push(Warning { frame: "crashd".to_string(), warning: totals.summary() });
        }
        report.crashd_totals = Some(totals);
    }
    report
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn totals_match_the_published_figures() {
        let mut cats = Vec::new();
        for car in [CarKind::Normal, CarKind::Rare] {
            for dmg in [Damage::Linear, Damage::TBone] {
                for int in [Intensity::Light, Intensity::Moderate, Intensity::Hard] {
                    let c = CrashdCategory::damaged(u32::try_from(cats.len()).unwrap_or(0) + 1, car, dmg, int);
                    cats.push(c.clean_twin());
                    cats.push(c);
                }
            }
        }
        // 15,340 scenes over the 24 folders, 3 cars each and 4 in the first 916: 46,936 cars
        let scenes: Vec<(&CrashdCategory, usize)> =
            (0..CRASHD_PUBLISHED_SCENES).map(|i| (&cats[i % cats.len()], if i < 916 { 4 } else { 3 })).collect();
        let t = CrashdTotals::of(scenes.iter().copied());
        assert_eq!((t.scenes, t.cars, t.damaged_classes, t.whole_set), (15_340, 46_936, 12, true));
        assert_eq!((t.damaged_scenes, t.clean_scenes), (7670, 7670));
        assert_eq!(t.matches_published, Some(true));
        assert!(t.summary().ends_with(": match"), "{}", t.summary());
        // one car fewer: differ; without the clean download: not compared
        let t = CrashdTotals::of(scenes.iter().map(|&(c, n)| (c, n)).skip(1).chain([(&cats[0], 3)]));
        assert_eq!(t.matches_published, Some(false));
        let damaged_only = CrashdTotals::of(scenes.iter().copied().filter(|(c, _)| c.damage != Damage::Clean));
        assert_eq!((damaged_only.whole_set, damaged_only.matches_published), (false, None));
        assert!(damaged_only.summary().contains("one download only"), "{}", damaged_only.summary());
        // unknown folders count as scenes but as neither half
        let unknown = CrashdCategory::unknown("extra");
        let t = CrashdTotals::of([(&unknown, 2)].into_iter());
        assert_eq!((t.scenes, t.cars, t.damaged_scenes, t.clean_scenes), (1, 2, 0, 0));
    }
}
