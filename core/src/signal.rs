//! Ctrl-C, SIGTERM, SIGHUP (a closed terminal or ssh session), SIGQUIT and SIGUSR1:
//! the run finishes its current step, writes a checkpoint and the outputs so far, says
//! how to resume, and exits with 128 plus the signal's number ([`interrupted_exit_code`]).

use std::sync::atomic::{AtomicI32, Ordering};

/// Exit code of a run stopped by SIGINT after writing its checkpoint (128 + 2); other
/// stop signals give 128 plus their own number ([`interrupted_exit_code`]).
pub const INTERRUPTED_EXIT_CODE: u8 = 130;

/// The signals that stop a run cleanly: SIGINT, SIGTERM, SIGHUP, SIGQUIT, SIGUSR1.
#[cfg(unix)]
pub const STOP_SIGNALS: [i32; 5] = [
    libc::SIGINT,
    libc::SIGTERM,
    libc::SIGHUP,
    libc::SIGQUIT,
    libc::SIGUSR1,
];

/// The signal that asked for a stop (SIGINT's 2 for [`request`]); 0: none.
static STOP: AtomicI32 = AtomicI32::new(0);

#[cfg(unix)]
extern "C" fn on_signal(sig: i32) {
    // Only an atomic store: async-signal-safe. The first signal is the one reported.
    let _ = STOP.compare_exchange(0, sig, Ordering::SeqCst, Ordering::SeqCst);
}

/// The signal dispositions a command-line tool wants: SIGPIPE back to its default (end
/// quietly: Rust ignores it, so `pdfem check X | head -1` would panic on the closed
/// pipe), and SIGXFSZ ignored, so that a file-size limit turns into a write error that
/// the run reports and cleans up after, as a full disk does, instead of killing it.
pub fn cli_dispositions() {
    #[cfg(unix)]
    // SAFETY: SIG_DFL for SIGPIPE and SIG_IGN for SIGXFSZ, no handler of ours.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
        libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
    }
}

/// SIGPIPE ignored, for a run: a closed terminal or pipe on stdout or stderr then makes
/// those writes fail (pdfem's own messages ignore the failure, [`crate::progress::line`])
/// instead of killing the process before it has written its files.
pub fn ignore_broken_pipes() {
    #[cfg(unix)]
    // SAFETY: SIG_IGN for SIGPIPE, no handler of ours.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_IGN);
    }
}

/// Whether a stop was asked for.
pub fn requested() -> bool {
    STOP.load(Ordering::SeqCst) != 0
}

/// The exit code of a run stopped by a signal: 128 plus the number of the signal that
/// asked first (130 for SIGINT and for [`request`]).
pub fn interrupted_exit_code() -> u8 {
    match STOP.load(Ordering::SeqCst) {
        n @ 1..=127 => 128 + n as u8,
        _ => INTERRUPTED_EXIT_CODE,
    }
}

/// The number of the signal that asked for the stop (2 for [`request`]); 0: none.
pub fn stop_signal() -> i32 {
    STOP.load(Ordering::SeqCst)
}

/// Records `sig` as the signal that stopped the run: on a job over several ranks, the
/// one a rank received, which the ranks share before they exit so that every rank (and
/// so `mpirun`) exits with the same code.
pub fn set_stop_signal(sig: i32) {
    STOP.store(sig, Ordering::SeqCst);
}

/// Asks for a stop from inside the process (what SIGINT does; tests use it).
pub fn request() {
    let _ = STOP.compare_exchange(0, 2, Ordering::SeqCst, Ordering::SeqCst);
}

/// Clears a request (before a new run in the same process).
pub fn clear() {
    STOP.store(0, Ordering::SeqCst);
}

/// The [`STOP_SIGNALS`] routed to pdfem's stop request for as long as this lives; the
/// dispositions before it (an embedding interpreter's own handlers, say) come back when
/// it is dropped. A stop request left over from an earlier run is cleared first.
/// Every run holds one (`pdfem::Case::run_with`, which the command line goes through too).
#[must_use = "the handlers are restored when the guard is dropped"]
pub struct ScopedHandlers {
    #[cfg(unix)]
    previous: [(i32, libc::sigaction); 5],
}

impl ScopedHandlers {
    /// Installs the handlers, keeping the previous ones.
    pub fn install() -> Self {
        clear();
        #[cfg(unix)]
        {
            let mut previous = STOP_SIGNALS.map(|sig| (sig, unsafe_zeroed()));
            for (sig, old) in previous.iter_mut() {
                // SAFETY: sigaction with a handler that only stores an atomic, and a
                // valid out-pointer for the previous action.
                unsafe {
                    let mut act: libc::sigaction = std::mem::zeroed();
                    act.sa_sigaction = on_signal as extern "C" fn(i32) as usize;
                    libc::sigemptyset(&mut act.sa_mask);
                    libc::sigaction(*sig, &act, old);
                }
            }
            Self { previous }
        }
        #[cfg(not(unix))]
        Self {}
    }
}

#[cfg(unix)]
fn unsafe_zeroed() -> libc::sigaction {
    // SAFETY: sigaction is a plain C struct; all-zero is a valid (default) value.
    unsafe { std::mem::zeroed() }
}

impl Drop for ScopedHandlers {
    fn drop(&mut self) {
        #[cfg(unix)]
        for (sig, old) in &self.previous {
            // SAFETY: restores the action sigaction returned on install.
            unsafe {
                libc::sigaction(*sig, old, std::ptr::null_mut());
            }
        }
    }
}
