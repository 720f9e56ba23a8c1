//! `sfcomp-firmware-sim`: see `docs/firmware-sim.md` and [`sfcomp_firmware_sim::cli`].
#![forbid(unsafe_code)]
fn main() {
    #[cfg(unix)]
    sfcomp_firmware_sim::signals::install();
    let code = sfcomp_firmware_sim::cli::run_cli(
        std::env::args_os(),
        &mut std::io::stdout().lock(),
        &mut std::io::stderr().lock(),
    );
    std::process::exit(code);
}
