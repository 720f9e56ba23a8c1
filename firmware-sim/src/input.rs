//! Input files read with a size limit: a path to `/dev/zero` or a wrong, huge
//! file is refused once the limit is read, instead of filling memory until the
//! kernel kills the process.

use std::io::Read;
use std::path::Path;

/// All of the file at `path`, unless it holds more than `limit` bytes.
///
/// # Errors
/// The open's or the read's message, or one naming the limit for `what`.
pub fn read_limited(path: &Path, limit: u64, what: &str) -> Result<Vec<u8>, String> {
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|f| f.take(limit.saturating_add(1)).read_to_end(&mut bytes))
        .map_err(|e| e.to_string())?;
    if bytes.len() as u64 > limit {
        return Err(format!(
            "more than {} MiB, the limit for {what} (is it the right file?)",
            limit >> 20
        ));
    }
    Ok(bytes)
}
