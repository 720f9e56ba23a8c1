//! The checks every command that writes `-o PATH` makes before it writes.

use crate::cli::error::CliError;
use std::path::{Path, PathBuf};

/// No command writes to a path it also reads: refuses `output` when it is the
/// same file as one of `files` (through a link or a second name too), or lies
/// inside one of `folders` (whose files the command reads). Each input comes
/// with what the command reads it as, for the message.
///
/// # Errors
/// [`CliError::OutputIsInput`], naming `output` and the input's role.
pub fn refuse_overwrite(
    output: &Path,
    files: &[(PathBuf, String)],
    folders: &[(PathBuf, String)],
) -> Result<(), CliError> {
    if is_dash(output) {
        // Standard output: no file of this command's to compare.
        return Ok(());
    }
    let refuse = |what: &String| Err(CliError::OutputIsInput(output.to_path_buf(), what.clone()));
    for (p, what) in files {
        if same_file(output, p) {
            return refuse(what);
        }
    }
    let Some(o) = canon(output) else {
        return Ok(());
    };
    for (d, what) in folders {
        if canon(d).is_some_and(|d| o.starts_with(d)) {
            return refuse(what);
        }
    }
    Ok(())
}

fn same_file(a: &Path, b: &Path) -> bool {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        if let (Ok(x), Ok(y)) = (std::fs::metadata(a), std::fs::metadata(b)) {
            // A hard link has another name but the same inode.
            return (x.dev(), x.ino()) == (y.dev(), y.ino());
        }
    }
    // Neither exists yet (a run's model.sfc before its first save): by name.
    matches!((canon(a), canon(b)), (Some(x), Some(y)) if x == y)
}

/// `p` with links and `..` resolved; for a file not there yet, its folder's
/// canonical path joined with its name.
fn canon(p: &Path) -> Option<PathBuf> {
    p.canonicalize().ok().or_else(|| {
        let dir = match p.parent() {
            Some(d) if !d.as_os_str().is_empty() => d.canonicalize().ok()?,
            _ => std::env::current_dir().ok()?,
        };
        Some(dir.join(p.file_name()?))
    })
}

/// Whether `-o PATH` is `-`: standard output, as for most Unix tools (`./-`
/// is a file of that name). It is written on descriptor 1 itself, so that
/// `>> log` appends and `{ ...; sfcomp ... -o -; } > f` keeps what came before.
pub fn is_dash(path: &Path) -> bool {
    path.as_os_str() == "-"
}

/// `path` as the "wrote ..." line names it.
pub fn shown(path: &Path) -> String {
    if is_dash(path) {
        "standard output".into()
    } else {
        path.display().to_string()
    }
}

/// Refuses `-o -` of a binary `what` when standard output is a terminal,
/// whose screen it would fill with bytes.
///
/// # Errors
/// [`CliError::BinaryToTerminal`].
pub fn refuse_binary_on_terminal(
    path: &Path,
    binary: Option<&'static str>,
) -> Result<(), CliError> {
    use std::io::IsTerminal;
    match binary {
        Some(what) if is_dash(path) && std::io::stdout().is_terminal() => {
            Err(CliError::BinaryToTerminal(what))
        }
        _ => Ok(()),
    }
}

/// Whether `path` is this process's stdout: the same file or pipe, however
/// named (`/dev/stdout`, `/proc/self/fd/1`, or the file stdout is redirected
/// to). The command's "wrote ..." line then goes to stderr, so that it does not
/// land in the data stream (`sfcomp export -o /dev/stdout | flasher`).
pub fn is_stdout(path: &Path) -> bool {
    if is_dash(path) {
        return true;
    }
    #[cfg(unix)]
    {
        use std::os::fd::AsFd;
        use std::os::unix::fs::MetadataExt;
        let fd = std::io::stdout().as_fd().try_clone_to_owned();
        let me = fd.map(std::fs::File::from).and_then(|f| f.metadata());
        if let (Ok(a), Ok(b)) = (std::fs::metadata(path), me) {
            return (a.dev(), a.ino()) == (b.dev(), b.ino());
        }
    }
    let _ = path;
    false
}
