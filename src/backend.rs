//! Run-time backend selection: one binary serves CPU (flex, ndarray) and GPU (wgpu).

use burn::tensor::{Device, DeviceType};

/// Keeps freed tensor buffers in the process heap instead of returning them to the kernel.
///
/// glibc serves allocations above its mmap threshold (128 KiB at first, adapting upward to
/// 32 MiB) with fresh `mmap`s and trims the heap top back to the kernel on free, so every op's
/// output buffer is faulted in and zeroed page by page: about 15 % of a training step in
/// kernel page-fault code on this machine. With the threshold at glibc's maximum (32 MiB, above
/// every activation of the paper-size model at batch 5) and trimming off, the buffers are
/// reused. Measured with `cargo bench --bench model`: inference at batch 5 3.81 → 3.35 s.
/// Peak memory is unchanged; the heap just does not shrink after the peak. Other platforms
/// keep their allocator's defaults, and so does a process with `VISTA_DEFAULT_MALLOC` set.
pub fn tune_allocator() {
    if std::env::var_os("VISTA_DEFAULT_MALLOC").is_some() {
        return;
    }
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets allocator parameters; it is called before other threads start.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
    }
}

/// Threads to spread independent work of one step over (rows of a batch, shards of a
/// training batch) on `device`: 1 on a GPU, else `VISTA_THREADS` when set, else every core.
/// See [`crate::model::vista::sharded`] for why this is ours and not Burn's.
pub fn compute_threads(device: &Device) -> usize {
    if !is_cpu(device) {
        return 1;
    }
    if let Some(n) = std::env::var("VISTA_THREADS")
        .ok()
        .and_then(|v| v.parse::<usize>().ok())
    {
        return n.max(1);
    }
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Whether `device` (with or without autodiff) is one of the CPU backends, flex or ndarray.
pub fn is_cpu(device: &Device) -> bool {
    let plain = device.clone().inner();
    #[allow(deprecated)]
    let cpu = plain == Device::flex() || plain == Device::ndarray();
    cpu
}

/// The compute backends a user can pick with `--backend`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// Burn's pure-Rust CPU backend (SIMD; one thread per op, see [`compute_threads`]).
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
