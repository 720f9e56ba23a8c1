//! `sfcomp export --format bin|ihex`: a blob as the flash image of a board's
//! slot. The slot image must be what the firmware's slot reader accepts (the
//! core's `slot::read`), the Intel HEX must hold exactly those bytes at the
//! slot's address (read back with GNU objcopy, a real consumer of the format),
//! and every bad combination of flags or input is a clear error with exit
//! status 2 (3 for a blob the loader refuses) and no file written.

use std::path::{Path, PathBuf};
use std::process::Command;

mod support;
use support::{sfcomp, text, tmp};

use sfcomp_core::slot::{self, Board};

fn golden_blob() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../firmware-sim/assets/pm2d_regular.sfc")
}

fn run_ok(args: &[&str]) -> String {
    let out = sfcomp(args);
    assert!(
        out.status.success(),
        "sfcomp {args:?}: {}",
        text(&out.stderr)
    );
    text(&out.stdout)
}

#[test]
fn a_slot_image_is_the_slot_header_then_the_blob_and_the_hex_holds_it_at_the_slot_address() {
    let dir = tmp("export-flash");
    std::fs::create_dir_all(&dir).unwrap();
    let blob_path = golden_blob();
    let blob = std::fs::read(&blob_path).unwrap();
    let bin = dir.join("b.bin");
    let hex = dir.join("b.hex");
    // The same blob for slot B of the STM32F405 at generation 7, in both formats.
    let export = |format: &str, out: &Path| {
        run_ok(&[
            "export",
            "--blob",
            blob_path.to_str().unwrap(),
            "--format",
            format,
            "--slot",
            "b",
            "--board",
            "netduinoplus2",
            "--generation",
            "7",
            "-o",
            out.to_str().unwrap(),
        ])
    };
    let said = export("bin", &bin);
    assert!(
        said.contains("slot B of netduinoplus2 at 0x080a0000, generation 7"),
        "{said}"
    );
    let image = std::fs::read(&bin).unwrap();
    let (header, got) = slot::read(&image).unwrap();
    assert_eq!((header.generation, got), (7, &blob[..]));
    assert_eq!(image.len(), slot::HEADER_LEN + blob.len());

    export("ihex", &hex);
    // objcopy writes the bytes from the lowest address in the file on.
    let back = dir.join("back.bin");
    let status = Command::new("objcopy")
        .args(["-I", "ihex", "-O", "binary"])
        .arg(&hex)
        .arg(&back)
        .status()
        .expect("GNU objcopy (binutils) runs");
    assert!(status.success());
    assert_eq!(std::fs::read(&back).unwrap(), image);
    // ... and that lowest address is slot B's.
    let first = std::fs::read_to_string(&hex).unwrap();
    let start = Board::NETDUINOPLUS2.slot_b.start;
    assert!(
        first.starts_with(&format!(":02000004{:04X}", start >> 16)),
        "{}",
        &first[..40]
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_flags_and_bad_blobs_are_named_and_write_nothing() {
    let dir = tmp("export-flash-bad");
    std::fs::create_dir_all(&dir).unwrap();
    let blob = golden_blob();
    let blob = blob.to_str().unwrap();
    let mut damaged = std::fs::read(blob).unwrap();
    let n = damaged.len();
    damaged[n - 9] ^= 0x08;
    let damaged_path = dir.join("damaged.sfc");
    std::fs::write(&damaged_path, &damaged).unwrap();
    let out = dir.join("out");
    let o = out.to_str().unwrap();
    let bad = damaged_path.to_str().unwrap();
    // Arguments after `export`, split at spaces (no path here has one).
    let cases = [
        (
            format!("--blob {blob} --format sfc --generation 3 -o {o}"),
            2,
            "use them with --format bin or ihex",
        ),
        (
            format!("--blob {blob} --format bin -o {o}"),
            2,
            "need --generation N",
        ),
        (
            format!("--blob {blob} --format ihex --generation 1 -o {o}"),
            2,
            "--format ihex needs --board",
        ),
        (
            format!("--blob {blob} --format ihex --board stm32 --generation 1 -o {o}"),
            2,
            "invalid value 'stm32' for '--board",
        ),
        (
            format!("--blob /nonexistent/m.sfc --format bin --generation 1 -o {o}"),
            2,
            "/nonexistent/m.sfc",
        ),
        (
            format!("--blob {bad} --format bin --generation 1 -o {o}"),
            3,
            "blob checksum mismatch",
        ),
        (
            format!("--run x --blob {blob} --format bin --generation 1 -o {o}"),
            2,
            "cannot be used with",
        ),
        // Writing over the input.
        (
            format!("--blob {bad} --format bin --generation 1 -o {bad}"),
            2,
            "is an input of this command",
        ),
    ];
    for (args, code, says) in cases {
        let mut all = vec!["export"];
        all.extend(args.split(' '));
        let r = sfcomp(&all);
        let err = text(&r.stderr);
        assert_eq!(r.status.code(), Some(code), "{args}: {err}");
        assert!(err.contains(says), "{args}: {err}");
        assert!(!err.contains("panicked"), "{err}");
        assert!(!out.exists(), "{args} wrote {o}");
    }
    assert_eq!(std::fs::read(&damaged_path).unwrap(), damaged);
    let _ = std::fs::remove_dir_all(&dir);
}
