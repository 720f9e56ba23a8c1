//! SIGINT and SIGTERM: a training command checkpoints and exits 130 (SIGINT) or
//! 143 (SIGTERM), 128 + the signal's number as shells report it; any other
//! command, or a second signal, exits at once with the same code. SIGTERM
//! again within [`ECHO`] of the first is that one passed on twice, not a
//! second one: GNU `timeout`, stopped with SIGTERM, sends it to its child and
//! then to the child's process group. (A second Ctrl-C always aborts.)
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

/// How long after the first signal the same one again is taken as its echo.
pub const ECHO: std::time::Duration = std::time::Duration::from_millis(500);

/// What a signal does.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Reaction {
    /// Stop at the end of the step and checkpoint (the first, while listening).
    Checkpoint,
    /// Nothing: the first one again, passed on twice.
    Echo,
    /// Exit at once (no command listens, or a second signal).
    Exit,
}

/// The rule: `first` (no signal came before), the code of the first one,
/// and the time since it.
fn reaction(
    first: bool,
    listening: bool,
    code: i32,
    first_code: i32,
    since_first: std::time::Duration,
) -> Reaction {
    match (first, listening) {
        (_, false) => Reaction::Exit,
        (true, true) => Reaction::Checkpoint,
        (false, true) if code == EXIT_SIGTERM && code == first_code && since_first < ECHO => {
            Reaction::Echo
        }
        (false, true) => Reaction::Exit,
    }
}

fn on_signal(code: i32) {
    static FIRST_AT: OnceLock<std::time::Instant> = OnceLock::new();
    let s = state();
    let first = s
        .code
        .compare_exchange(0, code, Ordering::SeqCst, Ordering::SeqCst)
        .is_ok();
    let since = FIRST_AT.get_or_init(std::time::Instant::now).elapsed();
    let listening = s.listening.load(Ordering::SeqCst);
    match reaction(first, listening, code, s.code.load(Ordering::SeqCst), since) {
        Reaction::Echo => {}
        Reaction::Exit => {
            if listening {
                crate::errln!("\nsecond signal: exiting without a checkpoint");
            }
            std::process::exit(code);
        }
        Reaction::Checkpoint => {
            s.stop.store(true, Ordering::SeqCst);
            crate::errln!(
                "\n{}: finishing this step and writing a checkpoint (again to abort)",
                if code == EXIT_SIGTERM {
                    "SIGTERM"
                } else {
                    "interrupt"
                }
            );
        }
    }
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
        crate::errln!("warning: signals will not checkpoint ({e})");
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
        crate::errln!("warning: signals will not checkpoint ({e})");
    }
}

/// Installs the Ctrl-C handler (non-Unix).
#[cfg(not(unix))]
pub fn install() {
    if let Err(e) = ctrlc::set_handler(|| on_signal(EXIT_SIGINT)) {
        crate::errln!("warning: Ctrl-C will not checkpoint ({e})");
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

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn the_same_signal_at_once_again_is_its_echo_and_any_other_a_second_one() {
        let ms = Duration::from_millis;
        let (term, int) = (EXIT_SIGTERM, EXIT_SIGINT);
        assert_eq!(
            reaction(true, true, term, term, ms(0)),
            Reaction::Checkpoint
        );
        assert_eq!(reaction(true, false, term, term, ms(0)), Reaction::Exit);
        // timeout(1)'s second copy, microseconds or a loaded machine's 100 ms later.
        assert_eq!(reaction(false, true, term, term, ms(0)), Reaction::Echo);
        assert_eq!(reaction(false, true, term, term, ms(100)), Reaction::Echo);
        // A user's second Ctrl-C, however quick, or another signal, aborts.
        assert_eq!(reaction(false, true, int, int, ms(0)), Reaction::Exit);
        assert_eq!(reaction(false, true, term, term, ECHO), Reaction::Exit);
        assert_eq!(reaction(false, true, int, term, ms(10)), Reaction::Exit);
        assert_eq!(reaction(false, false, term, term, ms(0)), Reaction::Exit);
    }
}
