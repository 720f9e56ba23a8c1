//! SIGINT, SIGTERM and SIGHUP: `sfcomp-firmware-sim` removes the temporary of
//! a trace it is writing and exits 130 (SIGINT), 143 (SIGTERM) or 129
//! (SIGHUP, a closed terminal), 128 + the signal's number as shells report
//! it. The default action would kill the process and leave the hidden
//! temporary beside the trace's path. SIGXFSZ (a trace past `ulimit -f`) is
//! blocked too and left unanswered: blocked, it makes the write fail with
//! "File too large", which the run reports as an unwritable output instead of
//! being killed by it.
//!
//! As in the trainer, the signals are blocked in every thread (the mask is set
//! before any other thread starts, and inherited) and awaited with `sigwait` on
//! a thread of their own, so no unsafe signal handler is needed.

use std::io::Write;
use std::os::fd::AsFd;

/// Exit status after SIGINT.
pub const EXIT_SIGINT: i32 = 130;
/// Exit status after SIGTERM.
pub const EXIT_SIGTERM: i32 = 143;
/// Exit status after SIGHUP.
pub const EXIT_SIGHUP: i32 = 129;

/// Blocks SIGINT, SIGTERM, SIGHUP and SIGXFSZ and starts the thread that
/// awaits them. Call first thing in `main`, before any other thread starts;
/// where either step fails, the signals keep their default action.
pub fn install() {
    use nix::sys::signal::{SigSet, Signal};
    let mut set = SigSet::empty();
    set.add(Signal::SIGINT);
    set.add(Signal::SIGTERM);
    set.add(Signal::SIGHUP);
    set.add(Signal::SIGXFSZ);
    if set.thread_block().is_err() {
        return;
    }
    let spawned = std::thread::Builder::new()
        .name("signals".into())
        .spawn(move || loop {
            match set.wait() {
                Ok(Signal::SIGTERM) => stop(EXIT_SIGTERM, "SIGTERM"),
                Ok(Signal::SIGHUP) => stop(EXIT_SIGHUP, "SIGHUP"),
                // The write that raised it fails with EFBIG and says so.
                Ok(Signal::SIGXFSZ) => {}
                Ok(_) => stop(EXIT_SIGINT, "interrupted"),
                Err(_) => std::thread::sleep(std::time::Duration::from_millis(10)),
            }
        });
    if spawned.is_err() {
        let _ = set.thread_unblock();
    }
}

/// Removes the trace's temporary, says so, and exits with `code`. The message
/// goes to a duplicate of stderr's descriptor: the command holds the
/// `Stderr` lock while it runs, so `eprintln!` here would wait for it forever.
fn stop(code: i32, what: &str) -> ! {
    let (removed, _no_new_temporaries) = crate::trace::remove_temporaries();
    let note = if removed > 0 {
        "; the unfinished trace was removed"
    } else {
        ""
    };
    if let Ok(fd) = std::io::stderr().as_fd().try_clone_to_owned() {
        let _ = writeln!(std::fs::File::from(fd), "\n{what}: stopped{note}");
    }
    std::process::exit(code)
}
