//! Backends by name (`--device flex|wgpu|cpu`): which burn device a name means in this build, never
//! `Device::default()` (which prefers wgpu when it is compiled in).

use burn::prelude::*;

/// A backend name this build does not have.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown or not compiled-in backend `{name}` (this build has: {available})")]
pub struct UnknownDevice {
    /// The name asked for.
    pub name: String,
    /// The backends compiled in, comma-separated.
    pub available: String,
}

/// The backend names this build has.
#[must_use]
pub fn available() -> Vec<&'static str> {
    let mut v = vec!["flex"];
    if cfg!(feature = "wgpu") {
        v.push("wgpu");
    }
    if cfg!(feature = "cpu") {
        v.push("cpu");
    }
    v
}

/// The instruction set burn-flex's SIMD kernels (macerator) dispatch to on this CPU, with the target
/// architecture: `x86_64 V4` (AVX-512), `x86_64 V3` (AVX2 and FMA), `x86_64 V2`, `x86_64 Scalar`, or another
/// architecture's level. The `flex` backend computes other bytes at another level (its kernels run on other
/// vector widths, and round differently): the same seed on two CPUs of one level gives the same bytes, on two levels two trainings that
/// differ like two seeds (docs/ARCHITECTURE.md, "Determinism"). The benchmark records it in every job's done
/// marker, and its report says when a table mixes levels.
#[must_use]
pub fn simd_level() -> String {
    format!("{} {:?}", std::env::consts::ARCH, macerator::Arch::detect())
}

/// The (non-autodiff) device of a backend name: `flex` always; `wgpu` with the `wgpu` feature; `cpu` (burn's
/// CubeCL/LLVM CPU backend) with the `cpu` feature.
///
/// # Errors
/// [`UnknownDevice`] naming the backends this build has.
pub fn device_by_name(name: &str) -> Result<Device, UnknownDevice> {
    match name {
        "flex" => Ok(Device::flex()),
        #[cfg(feature = "wgpu")]
        "wgpu" => Ok(Device::wgpu(burn::prelude::DeviceKind::DefaultDevice)),
        #[cfg(feature = "cpu")]
        "cpu" => Ok(Device::cpu()),
        other => Err(UnknownDevice { name: other.to_string(), available: available().join(", ") }),
    }
}

/// Runs `draw` with the device's generator seeded with `seed`, alone: burn's generator is one for the whole
/// process (every device, every thread), so a draw between another thread's `seed` and its draws would change
/// both threads' values. Every seeded draw of this workspace (fresh weights, test inputs) goes through here, one
/// at a time; `draw` must draw everything it needs before returning (burn initialises a parameter lazily, at its
/// first read: [`crate::PointPillars::seeded`] reads every one).
pub fn with_seed<T>(device: &Device, seed: u64, draw: impl FnOnce() -> T) -> T {
    static SEEDING: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _alone = SEEDING.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    device.seed(seed);
    draw()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_map_to_devices_or_a_typed_error() {
        assert!(device_by_name("flex").is_ok());
        let e = device_by_name("tpu").unwrap_err();
        assert_eq!(e.name, "tpu");
        assert!(e.to_string().contains("this build has: flex"), "{e}");
    }

    #[test]
    fn the_simd_level_is_the_cpus() {
        let level = simd_level();
        assert!(level.starts_with(&format!("{} ", std::env::consts::ARCH)), "{level}");
        #[cfg(target_arch = "x86_64")]
        {
            let v4 = ["avx512f", "avx512bw", "avx512cd", "avx512dq", "avx512vl"];
            let has = |f: &str| match f {
                "avx512f" => std::arch::is_x86_feature_detected!("avx512f"),
                "avx512bw" => std::arch::is_x86_feature_detected!("avx512bw"),
                "avx512cd" => std::arch::is_x86_feature_detected!("avx512cd"),
                "avx512dq" => std::arch::is_x86_feature_detected!("avx512dq"),
                "avx512vl" => std::arch::is_x86_feature_detected!("avx512vl"),
                "avx2" => std::arch::is_x86_feature_detected!("avx2"),
                _ => std::arch::is_x86_feature_detected!("fma"),
            };
            if v4.iter().all(|f| has(f)) {
                assert_eq!(level, "x86_64 V4");
            } else if !has("avx512f") && has("avx2") && has("fma") {
                assert_eq!(level, "x86_64 V3");
            }
        }
    }
}
