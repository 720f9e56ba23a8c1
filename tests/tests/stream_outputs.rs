//! Outputs that are streams rather than files, for both binaries (`sfcomp
//! export -o`, `sfcomp-firmware-sim run --trace`).
//!
//! - A FIFO that no process reads yet: opening it for writing waits for a
//!   reader, as for any program; each binary says so on stderr first instead
//!   of hanging silently, and the reader that comes then gets the whole
//!   output. The FIFO stays a FIFO.
//! - The process's own stdout (`/dev/stdout`, redirected to a file or a
//!   pipe): the output is written through stdout's descriptor, and the
//!   command's own report goes to stderr, so neither corrupts the other.

use std::io::{BufRead, BufReader};
use std::os::unix::fs::FileTypeExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use sfcomp_tests::bin_dir;

/// A new FIFO `pipe` in a fresh folder named after `name`.
fn fifo(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("sfcomp-fifo-{name}-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("pipe");
    let made = Command::new("mkfifo").arg(&p).status().unwrap();
    assert!(made.success(), "mkfifo {}", p.display());
    p
}

/// Runs `cmd`, which writes to the FIFO `fifo` that nothing reads yet: its
/// first line on stderr must say that it waits for a reader of `fifo`, and it
/// must still be waiting; then reads the FIFO to its end, checks that the
/// command succeeded and that `fifo` is still a FIFO, and returns what it read.
fn waits_for_a_reader(mut cmd: Command, fifo: &Path) -> Vec<u8> {
    let mut child = cmd
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (tx, rx) = mpsc::channel();
    let stderr = child.stderr.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    let said = match rx.recv_timeout(Duration::from_secs(30)) {
        Ok(l) => l,
        Err(e) => {
            let _ = child.kill();
            panic!("nothing said on stderr while waiting for a reader: {e}");
        }
    };
    let want = format!("waiting for a process to read {}", fifo.display());
    assert!(said.contains(&want), "{said}");
    assert!(
        child.try_wait().unwrap().is_none(),
        "it waits for the reader"
    );
    let got = std::fs::read(fifo).unwrap();
    let status = child.wait().unwrap();
    assert!(status.success(), "{status}");
    let kind = std::fs::symlink_metadata(fifo).unwrap().file_type();
    assert!(kind.is_fifo(), "the FIFO was replaced");
    got
}

/// The Pointmass2D composition blob the simulator ships.
fn blob() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../firmware-sim/assets/pm2d_regular.sfc")
}

#[test]
fn export_onto_a_fifo_without_a_reader_says_it_waits_for_one() {
    let out = fifo("export");
    let mut cmd = Command::new(bin_dir().join("sfcomp"));
    cmd.args(["export", "--blob"]).arg(blob());
    cmd.args("--format ihex --board netduinoplus2 --generation 1 -o".split(' '));
    cmd.arg(&out);
    let hex = String::from_utf8(waits_for_a_reader(cmd, &out)).unwrap();
    // Intel HEX: records of ':' and hex digits, the end-of-file record last,
    // and data for the slot header and the whole blob.
    assert!(hex.lines().all(|l| l.starts_with(':')), "{hex}");
    assert_eq!(hex.lines().last(), Some(":00000001FF"));
    let data: usize = hex
        .lines()
        .filter(|l| l.get(7..9) == Some("00"))
        .filter_map(|l| usize::from_str_radix(l.get(1..3)?, 16).ok())
        .sum();
    let size = std::fs::metadata(blob()).unwrap().len() as usize;
    assert_eq!(data, 64 + size, "slot header + blob");
    std::fs::remove_dir_all(out.parent().unwrap()).ok();
}

#[test]
fn a_trace_onto_a_fifo_without_a_reader_says_it_waits_for_one() {
    let out = fifo("trace");
    let mut cmd = Command::new(bin_dir().join("sfcomp-firmware-sim"));
    cmd.args(["run", "--model"]).arg(blob());
    cmd.args(["--episodes", "1", "--trace"]).arg(&out);
    let got = waits_for_a_reader(cmd, &out);
    let csv = String::from_utf8(got).unwrap();
    assert!(csv.starts_with("episode,tick,"), "{csv}");
    assert!(csv.lines().count() > 2, "{csv}");
    let dir = out.parent().unwrap();
    let names: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names, ["pipe"], "no temporary beside the FIFO");
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn a_trace_onto_stdout_keeps_a_redirect_and_sends_the_report_to_stderr() {
    let dir = fifo("stdout").parent().unwrap().to_path_buf();
    let file = dir.join("out.csv");
    std::fs::write(&file, "PREFIX\n").unwrap();
    // `>> out.csv`: stdout opened for appending.
    let append = std::fs::OpenOptions::new()
        .append(true)
        .open(&file)
        .unwrap();
    let o = Command::new(bin_dir().join("sfcomp-firmware-sim"))
        .args(["run", "--model"])
        .arg(blob())
        .args(["--episodes", "1", "--trace", "/dev/stdout"])
        .stdout(append)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    let got = std::fs::read_to_string(&file).unwrap();
    assert!(got.starts_with("PREFIX\nepisode,tick,"), "{got}");
    assert!(
        !got.contains("model "),
        "the report went into the trace: {got}"
    );
    assert!(err.contains("model ") && err.contains("timing"), "{err}");
    // Onto a pipe: the trace alone on stdout.
    let o = Command::new(bin_dir().join("sfcomp-firmware-sim"))
        .args(["run", "--model"])
        .arg(blob())
        .args(["--episodes", "1", "--trace", "/dev/stdout"])
        .output()
        .unwrap();
    let got = String::from_utf8(o.stdout).unwrap();
    assert!(
        got.starts_with("episode,tick,") && !got.contains("model "),
        "{got}"
    );
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn export_onto_stdout_keeps_its_report_out_of_the_data() {
    let o = Command::new(bin_dir().join("sfcomp"))
        .args(["export", "--blob"])
        .arg(blob())
        .args("--format ihex --board netduinoplus2 --generation 1 -o /dev/stdout".split(' '))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    let hex = String::from_utf8(o.stdout).unwrap();
    assert!(
        hex.lines().all(|l| l.starts_with(':')),
        "not Intel HEX alone"
    );
    assert_eq!(hex.lines().last(), Some(":00000001FF"));
    assert!(err.contains("wrote /dev/stdout (Intel HEX"), "{err}");
}
