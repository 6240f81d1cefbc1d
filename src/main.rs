//! The `mppi-racing` command; everything it does lives in [`mppi_racing::cli`].

fn main() -> std::process::ExitCode {
    mppi_racing::cli::main()
}
