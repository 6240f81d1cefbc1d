//! A wgpu device: each GPU backend `mppi::make_backend` builds opens its own (so every GPU run
//! of a bench, sweep or robustness batch has one), and the viewer opens one that its MPPI kernels
//! and its renderer share, the renderer receiving it through eframe's `WgpuSetup::Existing`; and
//! the [`FanSource`] through which the renderer draws the kernels' sampled paths.
//!
//! Adapter choice honours `WGPU_BACKEND` (which APIs to try; Vulkan, Metal and DX12 otherwise) and `WGPU_ADAPTER_NAME` (a
//! case-insensitive substring of the adapter's name). Device loss and errors nobody captured are
//! remembered and turned into a [`GpuError`] at the next [`GpuContext::check`], and every wait on
//! the GPU is bounded, so a failing GPU ends a run with a message instead of a panic or a hang.

mod fan;

pub use fan::FanSource;

use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::time::Duration;

/// How long one wait on the GPU may take before the work is declared lost. Lavapipe runs an MPPI
/// iteration in milliseconds; a wait this long means the device has stopped answering.
pub const WAIT_TIMEOUT: Duration = Duration::from_secs(10);

/// What can go wrong with the GPU.
#[derive(Debug, Clone, thiserror::Error)]
pub enum GpuError {
    /// No adapter could run compute shaders.
    #[error("no GPU adapter with compute shaders{0}")]
    NoAdapter(String),
    /// The adapter refused to create a device.
    #[error("GPU adapter {adapter}: cannot create a device: {reason}")]
    Device {
        /// The adapter.
        adapter: String,
        /// Its reason.
        reason: String,
    },
    /// A WGSL module or pipeline failed validation.
    #[error("GPU shader {label} failed to compile: {message}")]
    Shader {
        /// Which module.
        label: String,
        /// The compiler's message.
        message: String,
    },
    /// The device was lost (driver reset, removal, out of memory).
    #[error("GPU device lost: {0}")]
    Lost(String),
    /// Submitted work did not finish in time.
    #[error("GPU work did not finish within {} s", .0.as_secs())]
    Timeout(Duration),
    /// Reading results back failed.
    #[error("GPU readback failed: {0}")]
    Map(String),
    /// The problem does not fit the device.
    #[error("GPU limits: {0}")]
    Limits(String),
    /// wgpu reported an error outside any scope (a validation error in submitted work).
    #[error("GPU error: {0}")]
    Uncaptured(String),
}

/// Faults reported by wgpu's callbacks, kept until the next check.
#[derive(Default)]
struct Faults {
    lost: Mutex<Option<String>>,
    uncaptured: Mutex<Option<String>>,
}

/// An instance, adapter, device and queue, created together by [`GpuContext::new`].
pub struct GpuContext {
    /// The wgpu instance (a renderer creates its surfaces from it).
    pub instance: wgpu::Instance,
    /// The adapter the device was created on.
    pub adapter: wgpu::Adapter,
    /// The device the kernels run on (in the viewer, shared with the renderer).
    pub device: wgpu::Device,
    /// Its queue.
    pub queue: wgpu::Queue,
    info: wgpu::AdapterInfo,
    faults: Arc<Faults>,
}

impl GpuContext {
    /// Opens the best compute-capable adapter: the one `WGPU_ADAPTER_NAME` names, otherwise a
    /// discrete GPU before an integrated, virtual or software one.
    ///
    /// # Errors
    /// [`GpuError::NoAdapter`] or [`GpuError::Device`].
    pub fn new() -> Result<Arc<Self>, GpuError> {
        // Vulkan, Metal and DX12 by default: wgpu's GL backend has no storage buffers in vertex
        // shaders on many drivers, and probing EGL prints noise on machines without a display.
        let instance = wgpu::Instance::new(
            wgpu::InstanceDescriptor {
                backends: wgpu::Backends::PRIMARY,
                ..wgpu::InstanceDescriptor::new_without_display_handle()
            }
            .with_env(),
        );
        let adapter = choose_adapter(&instance)?;
        let info = adapter.get_info();
        let available = adapter.limits();
        // What the MPPI kernels need, requested explicitly: seven storage buffers (six, and the
        // parameters when they outgrow the uniform binding), buffers as large as the adapter
        // allows (the sampled paths grow with M) and a uniform binding of up to 64 KiB for the
        // nominal and cost parameters (D3D12's constant-buffer size); the rest stays at the
        // downlevel defaults every compute-capable adapter meets.
        let required_limits = wgpu::Limits {
            max_storage_buffers_per_shader_stage: 7,
            max_uniform_buffer_binding_size: available.max_uniform_buffer_binding_size.min(1 << 16),
            max_storage_buffer_binding_size: available.max_storage_buffer_binding_size,
            max_buffer_size: available.max_buffer_size,
            max_compute_workgroup_size_x: 256,
            max_compute_invocations_per_workgroup: 256,
            ..wgpu::Limits::downlevel_defaults()
        };
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("mppi-racing"),
            required_limits,
            // Where the adapter has them, so that `bench-solver --kernels` can time each kernel.
            required_features: adapter.features() & wgpu::Features::TIMESTAMP_QUERY,
            ..Default::default()
        }))
        .map_err(|e| GpuError::Device {
            adapter: describe(&info),
            reason: e.to_string(),
        })?;
        let faults = Arc::new(Faults::default());
        let lost = Arc::clone(&faults);
        device.set_device_lost_callback(move |reason, message| {
            *lock(&lost.lost) = Some(format!("{reason:?}: {message}"));
        });
        let uncaptured = Arc::clone(&faults);
        device.on_uncaptured_error(Arc::new(move |error: wgpu::Error| {
            lock(&uncaptured.uncaptured).get_or_insert_with(|| error.to_string());
        }));
        Ok(Arc::new(Self {
            instance,
            adapter,
            device,
            queue,
            info,
            faults,
        }))
    }

    /// The adapter in words: name, API, kind and driver version, e.g.
    /// `llvmpipe (LLVM 15.0.6, 256 bits) (Vulkan, Cpu; driver Mesa 22.3.6 (LLVM 15.0.6))`.
    #[must_use]
    pub fn adapter_name(&self) -> String {
        describe(&self.info)
    }

    /// Whether the adapter is a software rasterizer running on the CPU (such as lavapipe).
    #[must_use]
    pub fn is_software(&self) -> bool {
        self.info.device_type == wgpu::DeviceType::Cpu
    }

    /// Fails if the device was lost or reported an error since the last check.
    ///
    /// # Errors
    /// [`GpuError::Lost`] or [`GpuError::Uncaptured`].
    pub fn check(&self) -> Result<(), GpuError> {
        if let Some(reason) = lock(&self.faults.lost).clone() {
            return Err(GpuError::Lost(reason));
        }
        // Reported once: the error belongs to the work submitted before it.
        if let Some(message) = lock(&self.faults.uncaptured).take() {
            return Err(GpuError::Uncaptured(message));
        }
        Ok(())
    }

    /// Compiles WGSL `source` and runs `build` (pipeline creation) under an error scope, so a
    /// module that fails validation is an error naming `label` instead of a panic.
    ///
    /// # Errors
    /// [`GpuError::Shader`].
    pub fn compile<T>(
        &self,
        label: &str,
        source: &str,
        build: impl FnOnce(&wgpu::ShaderModule) -> T,
    ) -> Result<T, GpuError> {
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let module = self
            .device
            .create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(label),
                source: wgpu::ShaderSource::Wgsl(source.into()),
            });
        let built = build(&module);
        match pollster::block_on(scope.pop()) {
            None => Ok(built),
            Some(error) => Err(GpuError::Shader {
                label: label.to_owned(),
                message: error.to_string(),
            }),
        }
    }

    /// Blocks until `submission` has finished, at most [`WAIT_TIMEOUT`].
    ///
    /// # Errors
    /// [`GpuError::Timeout`], or the fault that stopped the device.
    pub fn wait(&self, submission: wgpu::SubmissionIndex) -> Result<(), GpuError> {
        let polled = self.device.poll(wgpu::PollType::Wait {
            submission_index: Some(submission),
            timeout: Some(WAIT_TIMEOUT),
        });
        self.check()?;
        polled.map(|_| ()).map_err(|e| match e {
            wgpu::PollError::Timeout => GpuError::Timeout(WAIT_TIMEOUT),
            other @ wgpu::PollError::WrongSubmissionIndex(..) => GpuError::Lost(other.to_string()),
        })
    }

    /// Copies the mapped contents of `buffer` (created with `MAP_READ`) after `submission`.
    ///
    /// # Errors
    /// [`GpuError::Map`], [`GpuError::Timeout`] or a device fault.
    pub fn read(
        &self,
        buffer: &wgpu::Buffer,
        submission: wgpu::SubmissionIndex,
    ) -> Result<Vec<u8>, GpuError> {
        let (sender, receiver) = std::sync::mpsc::channel();
        buffer.map_async(wgpu::MapMode::Read, .., move |result| {
            // The receiver only disappears if this function already returned with an error.
            let _ = sender.send(result);
        });
        self.wait(submission)?;
        match receiver.recv_timeout(WAIT_TIMEOUT) {
            Ok(Ok(())) => {}
            Ok(Err(e)) => return Err(GpuError::Map(e.to_string())),
            Err(_) => return Err(GpuError::Map("the map callback never ran".into())),
        }
        let bytes = buffer
            .get_mapped_range(..)
            .map_err(|e| GpuError::Map(e.to_string()))?
            .to_vec();
        buffer.unmap();
        Ok(bytes)
    }
}

/// A fault slot, usable even if a callback panicked while holding it.
fn lock(slot: &Mutex<Option<String>>) -> MutexGuard<'_, Option<String>> {
    slot.lock().unwrap_or_else(PoisonError::into_inner)
}

/// The adapter `WGPU_ADAPTER_NAME` names, or the most capable compute adapter.
fn choose_adapter(instance: &wgpu::Instance) -> Result<wgpu::Adapter, GpuError> {
    let adapters = pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()));
    let names: Vec<String> = adapters.iter().map(|a| describe(&a.get_info())).collect();
    let wanted = std::env::var("WGPU_ADAPTER_NAME")
        .ok()
        .map(|n| n.to_lowercase());
    let rank = |t: wgpu::DeviceType| match t {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Other => 3,
        wgpu::DeviceType::Cpu => 4,
    };
    let mut candidates: Vec<wgpu::Adapter> = adapters
        .into_iter()
        .filter(|a| {
            a.get_downlevel_capabilities()
                .flags
                .contains(wgpu::DownlevelFlags::COMPUTE_SHADERS)
        })
        .filter(|a| {
            wanted
                .as_ref()
                .is_none_or(|w| a.get_info().name.to_lowercase().contains(w))
        })
        .collect();
    candidates.sort_by_key(|a| rank(a.get_info().device_type));
    candidates.into_iter().next().ok_or_else(|| {
        let found = if names.is_empty() {
            String::from(
                " (no adapter found; is a Vulkan driver such as mesa-vulkan-drivers installed?)",
            )
        } else {
            format!(" among: {}", names.join("; "))
        };
        match wanted {
            Some(w) => GpuError::NoAdapter(format!(" named like WGPU_ADAPTER_NAME={w:?}{found}")),
            None => GpuError::NoAdapter(found),
        }
    })
}

fn describe(info: &wgpu::AdapterInfo) -> String {
    // The driver's version matters to a benchmark: lavapipe of Mesa 25.0 runs the same kernels
    // 15–27 % faster than Mesa 22.3's.
    let driver = if info.driver_info.is_empty() {
        String::new()
    } else {
        format!("; driver {}", info.driver_info)
    };
    format!(
        "{} ({:?}, {:?}{driver})",
        info.name, info.backend, info.device_type
    )
}
