//! SIGINT and SIGTERM: a training command checkpoints and exits 130 (SIGINT) or
//! 143 (SIGTERM), 128 + the signal's number as shells report it; any other
//! command, or a second signal, exits at once with the same code.
//!
//! On Unix both signals are blocked in every thread (the mask is set before any
//! thread starts and inherited) and awaited with `sigwait` on one thread of
//! their own, so which signal came is known, with no unsafe signal handler.
//! Elsewhere the `ctrlc` crate sets the flag (exit 130 for either).

use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};
use std::sync::{Arc, OnceLock};

/// Exit status after SIGINT.
pub const EXIT_SIGINT: i32 = 130;
/// Exit status after SIGTERM.
pub const EXIT_SIGTERM: i32 = 143;

struct State {
    /// Set on the first signal while a command listens.
    stop: Arc<AtomicBool>,
    /// A training command checkpoints on a signal.
    listening: AtomicBool,
    /// The exit status the first signal asks for (0: none came).
    code: AtomicI32,
}

fn state() -> &'static State {
    static S: OnceLock<State> = OnceLock::new();
    S.get_or_init(|| State {
        stop: Arc::new(AtomicBool::new(false)),
        listening: AtomicBool::new(false),
        code: AtomicI32::new(0),
    })
}

fn on_signal(code: i32) {
    let s = state();
    let first = s
        .code
        .compare_exchange(0, code, Ordering::SeqCst, Ordering::SeqCst)
        .is_ok();
    if !first || !s.listening.load(Ordering::SeqCst) {
        if s.listening.load(Ordering::SeqCst) {
            eprintln!("\nsecond signal: exiting without a checkpoint");
        }
        std::process::exit(code);
    }
    s.stop.store(true, Ordering::SeqCst);
    eprintln!(
        "\n{}: finishing this step and writing a checkpoint (again to abort)",
        if code == EXIT_SIGTERM {
            "SIGTERM"
        } else {
            "interrupt"
        }
    );
}

/// Blocks SIGINT and SIGTERM and starts the thread that awaits them. Call first
/// thing in `main`, before any other thread starts.
#[cfg(unix)]
pub fn install() {
    use nix::sys::signal::{SigSet, Signal};
    let mut set = SigSet::empty();
    set.add(Signal::SIGINT);
    set.add(Signal::SIGTERM);
    if let Err(e) = set.thread_block() {
        eprintln!("warning: signals will not checkpoint ({e})");
        return;
    }
    let spawned = std::thread::Builder::new()
        .name("signals".into())
        .spawn(move || loop {
            match set.wait() {
                Ok(Signal::SIGTERM) => on_signal(EXIT_SIGTERM),
                Ok(_) => on_signal(EXIT_SIGINT),
                Err(_) => std::thread::sleep(std::time::Duration::from_millis(10)),
            }
        });
    if let Err(e) = spawned {
        let _ = set.thread_unblock();
        eprintln!("warning: signals will not checkpoint ({e})");
    }
}

/// Installs the Ctrl-C handler (non-Unix).
#[cfg(not(unix))]
pub fn install() {
    if let Err(e) = ctrlc::set_handler(|| on_signal(EXIT_SIGINT)) {
        eprintln!("warning: Ctrl-C will not checkpoint ({e})");
    }
}

/// From now on a signal sets the returned flag (checkpoint, then stop) instead
/// of ending the process.
pub fn listen() -> Arc<AtomicBool> {
    let s = state();
    s.listening.store(true, Ordering::SeqCst);
    s.stop.clone()
}

/// Whether a stopping signal has come.
pub fn signalled() -> bool {
    state().code.load(Ordering::SeqCst) != 0
}

/// Ends the process with 130 or 143 if a signal came (after the checkpoint).
pub fn exit_if_signalled() {
    let code = state().code.load(Ordering::SeqCst);
    if code != 0 {
        std::process::exit(code);
    }
}
