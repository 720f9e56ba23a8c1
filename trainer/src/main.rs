//! `sfcomp`: the trainer's command line (see `sfcomp --help`).
#![forbid(unsafe_code)]

fn main() -> std::process::ExitCode {
    sfcomp_trainer::cli::main()
}
