//! Run-time backend selection: one binary serves CPU (flex, ndarray) and GPU (wgpu).

use burn::tensor::{Device, DeviceType};

/// The compute backends a user can pick with `--backend`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// Burn's pure-Rust CPU backend (SIMD + rayon); the default.
    #[default]
    Flex,
    /// The older ndarray CPU backend.
    Ndarray,
    /// WebGPU/Vulkan through wgpu: a GPU, or a software Vulkan device (lavapipe).
    Wgpu,
}

impl std::str::FromStr for Backend {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "flex" => Ok(Self::Flex),
            "ndarray" => Ok(Self::Ndarray),
            "wgpu" => Ok(Self::Wgpu),
            other => Err(format!(
                "unknown backend {other:?} (expected flex, ndarray or wgpu)"
            )),
        }
    }
}

impl Backend {
    /// The device, or an error when no wgpu adapter exists (rather than a panic on first use).
    pub fn device(self) -> Result<Device, String> {
        match self {
            Self::Flex => Ok(Device::flex()),
            // Deprecated in Burn 0.22 in favour of flex; kept as the reference CPU backend.
            #[allow(deprecated)]
            Self::Ndarray => Ok(Device::ndarray()),
            Self::Wgpu => wgpu_device().ok_or_else(|| {
                "no wgpu adapter found (install a GPU driver, or mesa-vulkan-drivers for \
                 software Vulkan)"
                    .to_string()
            }),
        }
    }
}

/// The first wgpu device, if the system has any adapter.
pub fn wgpu_device() -> Option<Device> {
    Device::enumerate(DeviceType::Wgpu)
        .into_vec()
        .into_iter()
        .next()
}
