//! The CrashD native layout (class folders, `anno/*.npy` corners, `lidar/*.bin`, `crashd_infos_kittiformat.pkl`).
//! Split along its seams: folder names (`category`), the pickle records and corners (`record`), reading
//! (`reader`) and writing (`writer`); every item is re-exported here, so paths stay `crashd_io::crashd::*`.

mod category;
mod reader;
mod record;
mod writer;

pub use crate::twin::{CarKind, CrashdCategory, CrashdFrameInfo, Damage, Intensity};
pub use reader::{CAR, ClassFolder, CrashdDir, CrashdOptions, class_folders, is_class_folder};
pub use record::{
    CrashdRecord, LocationConvention, RotationConvention, box_from_corners, corners_of, records_from_value,
    records_to_value,
};
pub use writer::{CrashdCar, CrashdFolderWriter, CrashdWriter};

/// The info pickle of each class folder.
pub const INFOS_FILE: &str = "crashd_infos_kittiformat.pkl";
