//! Writes memory.x (where cortex-m-rt's link.x finds it) and `board.rs` for the
//! board named by `SFCOMP_M4_BOARD` (default `mps2-an386`), both from
//! sfcomp-core's board table, so the linker, the firmware's slot reader and
//! the exporter's `--board` share one set of addresses. The image's FLASH
//! region ends where slot A begins: an image that grew into the slots fails
//! to link instead of overwriting a model.
use std::{env, fs, path::PathBuf, process};

use sfcomp_core::slot::Board;

fn main() {
    println!("cargo:rerun-if-env-changed=SFCOMP_M4_BOARD");
    let name = env::var("SFCOMP_M4_BOARD").unwrap_or_else(|_| "mps2-an386".into());
    let Some(board) = Board::by_name(&name) else {
        let known: Vec<_> = Board::ALL.iter().map(|b| b.name).collect();
        eprintln!("SFCOMP_M4_BOARD=`{name}` is not a board sfcomp knows (known: {known:?})");
        process::exit(1);
    };
    let out = PathBuf::from(env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    let memory = format!(
        "/* Written by build.rs for {name} ({}) from sfcomp-core's board table\n   \
         (core/src/slot/board.rs). Slot A starts at {:#010x}, slot B at {:#010x}. */\n\
         MEMORY\n{{\n  FLASH : ORIGIN = {:#010x}, LENGTH = {}\n  RAM   : ORIGIN = {:#010x}, LENGTH = {}\n}}\n",
        board.description,
        board.slot_a.start,
        board.slot_b.start,
        board.firmware.start,
        board.firmware.len,
        board.ram.start,
        board.ram.len,
    );
    fs::write(out.join("memory.x"), memory).expect("write memory.x");
    let konst = name.to_uppercase().replace('-', "_");
    fs::write(
        out.join("board.rs"),
        format!("/// The board this image is built for.\npub const BOARD: Board = Board::{konst};\n"),
    )
    .expect("write board.rs");
    println!("cargo:rustc-link-search={}", out.display());
    // cortex-m-rt's linker script (it includes memory.x). Here rather than in
    // .cargo/config.toml so that a RUSTFLAGS from the environment cannot drop it.
    println!("cargo:rustc-link-arg=-Tlink.x");
}
