//! The user's input files, read with a size limit: a path to `/dev/zero`, a
//! FIFO whose writer never stops, or a mistaken multi-gigabyte file is refused
//! with an error naming the limit, instead of filling memory until the kernel
//! kills the process (which then also ignores Ctrl-C, being stuck in the read).

use std::io::{self, Read};
use std::path::Path;

/// The largest TOML file read (a preset, a config, a search space): 1 MiB, a
/// thousand times the largest preset.
pub const TOML_BYTES: u64 = 1 << 20;

/// The largest model blob read: 256 MiB. The format's networks take hundreds
/// of KiB; the loader caps a blob at 4 GiB, which would only be read to be
/// refused.
pub const BLOB_BYTES: u64 = 256 << 20;

/// The largest `metrics.jsonl` read: 1 GiB, about a million evaluation
/// records (a `paper` run writes 26). The Python package reads it with the
/// same limit.
pub const METRICS_BYTES: u64 = 1 << 30;

/// The largest `sfcomp act` input read: 16 MiB of JSON, about 250 000
/// observation rows of full-precision numbers (more go through in several
/// calls). Every row's diagnostics are held until the answer is written
/// (docs/import-act.md has the measured peak), so this also bounds the memory
/// an answer takes.
pub const ACT_INPUT_BYTES: u64 = 16 << 20;

/// All of `r`, unless it holds more than `limit` bytes.
///
/// # Errors
/// The read's, or [`io::ErrorKind::InvalidData`] past the limit.
pub fn read_limited(r: impl Read, limit: u64) -> io::Result<Vec<u8>> {
    read_into(r, limit, Vec::new())
}

/// [`read_limited`] into `v` (reserved by the caller).
fn read_into(r: impl Read, limit: u64, mut v: Vec<u8>) -> io::Result<Vec<u8>> {
    r.take(limit.saturating_add(1)).read_to_end(&mut v)?;
    if v.len() as u64 > limit {
        return Err(io::Error::new(
            io::ErrorKind::InvalidData,
            format!(
                "more than {} MiB, the limit for this input (is it the right file?)",
                limit >> 20
            ),
        ));
    }
    Ok(v)
}

/// The file at `path`, unless it holds more than `limit` bytes.
///
/// # Errors
/// As [`read_limited`], or the open's.
pub fn read_file(path: &Path, limit: u64) -> io::Result<Vec<u8>> {
    let file = std::fs::File::open(path)?;
    // A size hint, so that a file of gigabytes is not read by doubling.
    let hint = file.metadata().map_or(0, |m| m.len()).min(limit);
    let v = Vec::with_capacity(usize::try_from(hint).unwrap_or(0).saturating_add(1));
    read_into(file, limit, v)
}

/// `Ok` for a regular file (through links), else an error saying what is
/// there: a FIFO would be waited on for ever, a device read without end.
///
/// # Errors
/// The path's metadata, or "it is a folder" / "not a regular file".
pub fn regular_file(path: &Path) -> io::Result<()> {
    let m = std::fs::metadata(path)?;
    if m.is_file() {
        Ok(())
    } else {
        Err(io::Error::other(if m.is_dir() {
            "it is a folder"
        } else {
            "not a regular file"
        }))
    }
}

/// The text file at `path` (UTF-8), unless it holds more than `limit` bytes.
///
/// # Errors
/// As [`read_file`], or [`io::ErrorKind::InvalidData`] for text that is not UTF-8.
pub fn read_text(path: &Path, limit: u64) -> io::Result<String> {
    text(read_file(path, limit)?)
}

/// `bytes` as UTF-8 text.
///
/// # Errors
/// [`io::ErrorKind::InvalidData`], as `std::fs::read_to_string` says it.
pub fn text(bytes: Vec<u8>) -> io::Result<String> {
    String::from_utf8(bytes).map_err(|_| {
        io::Error::new(
            io::ErrorKind::InvalidData,
            "stream did not contain valid UTF-8",
        )
    })
}

/// The user's text `s` as a message shows it: control characters, quotes and
/// backslashes escaped as Rust writes them (`\u{1b}`, `\0`, `\"`), cut after
/// `max_chars` characters (marked `...`); with the size in bytes of a cut one.
/// Raw, a name or key from a file could clear the terminal, forge a log line
/// or hide behind a NUL, and a huge one would bury the message.
pub fn escaped(s: &str, max_chars: usize) -> (String, Option<usize>) {
    match s.char_indices().nth(max_chars) {
        None => (s.escape_debug().to_string(), None),
        Some((cut, _)) => (format!("{}...", s[..cut].escape_debug()), Some(s.len())),
    }
}

/// [`escaped`], a cut text followed by its size.
pub fn shown(s: &str, max_chars: usize) -> String {
    match escaped(s, max_chars) {
        (t, None) => t,
        (t, Some(n)) => format!("{t} ({n} bytes)"),
    }
}

/// How much of a line of the user's TOML an error message quotes.
pub const TOML_LINE_CHARS: usize = 200;

/// A parser's message about the user's text with each line cut after
/// `max_chars` characters (marked `...`): TOML's errors quote the line at
/// fault, which for a generated file can be a 20 000-character line.
pub fn clip_lines(message: &str, max_chars: usize) -> String {
    message
        .lines()
        .map(|l| match l.char_indices().nth(max_chars) {
            Some((i, _)) => format!("{}...", &l[..i]),
            None => l.to_string(),
        })
        .collect::<Vec<_>>()
        .join("\n")
}
