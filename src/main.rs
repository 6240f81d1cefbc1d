//! The `mppi-racing` command; everything it does lives in [`mppi_racing::cli`].

fn main() -> std::process::ExitCode {
    quiet_device_select();
    mppi_racing::cli::main()
}

/// Mesa's device-select Vulkan layer, loaded into every Vulkan instance, asks Wayland for the
/// default GPU, and without `XDG_RUNTIME_DIR` (a headless machine, CI, a container) libwayland
/// prints `error: XDG_RUNTIME_DIR is invalid or not set in the environment.` for each instance
/// the adapter probe of `--backend auto` creates, before a correct run. The layer only reorders
/// the adapters, which `gpu::GpuContext::new` ranks itself, so there it is switched off
/// (`NODEVICE_SELECT=1`, the layer's own switch; a value the user set is kept).
fn quiet_device_select() {
    if std::env::var_os("XDG_RUNTIME_DIR").is_none()
        && std::env::var_os("NODEVICE_SELECT").is_none()
    {
        // SAFETY: the first statement of `main`, before any thread exists, so no other thread
        // reads or writes the environment meanwhile (the condition of `set_var`).
        #[allow(unsafe_code)]
        unsafe {
            std::env::set_var("NODEVICE_SELECT", "1");
        }
    }
}
