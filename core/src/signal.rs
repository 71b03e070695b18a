//! Ctrl-C and SIGTERM: the run finishes its current step, writes a checkpoint and the
//! outputs so far, says how to resume, and exits with [`INTERRUPTED_EXIT_CODE`].

use std::sync::atomic::{AtomicBool, Ordering};

/// Exit code of a run stopped by a signal after writing its checkpoint (128 + SIGINT).
pub const INTERRUPTED_EXIT_CODE: u8 = 130;

static STOP: AtomicBool = AtomicBool::new(false);

#[cfg(unix)]
extern "C" fn on_signal(_: i32) {
    // Only an atomic store: async-signal-safe.
    STOP.store(true, Ordering::SeqCst);
}

#[cfg(unix)]
extern "C" {
    // The handler as a word: a function address, or SIG_DFL (0).
    fn signal(signum: i32, handler: usize) -> usize;
}

/// Installs the handler for SIGINT and SIGTERM.
pub fn install() {
    #[cfg(unix)]
    // SAFETY: `signal` from the C library with a handler that only stores an atomic.
    unsafe {
        signal(2, on_signal as extern "C" fn(i32) as usize);
        signal(15, on_signal as extern "C" fn(i32) as usize);
    }
}

/// The signal dispositions a command-line tool wants: SIGPIPE back to its default (end
/// quietly: Rust ignores it, so `pdfem check X | head -1` would panic on the closed
/// pipe), and SIGXFSZ ignored, so that a file-size limit turns into a write error that
/// the run reports and cleans up after, as a full disk does, instead of killing it.
pub fn cli_dispositions() {
    #[cfg(unix)]
    // SAFETY: SIG_DFL (0) for SIGPIPE (13), SIG_IGN (1) for SIGXFSZ (25 on Linux).
    unsafe {
        signal(13, 0);
        #[cfg(target_os = "linux")]
        signal(25, 1);
    }
}

/// Whether a stop was asked for.
pub fn requested() -> bool {
    STOP.load(Ordering::SeqCst)
}

/// Asks for a stop from inside the process (what a signal does; tests use it).
pub fn request() {
    STOP.store(true, Ordering::SeqCst);
}

/// Clears a request (before a new run in the same process).
pub fn clear() {
    STOP.store(false, Ordering::SeqCst);
}

/// SIGINT and SIGTERM routed to pdfem's stop request for as long as this lives; the
/// dispositions before it (an embedding interpreter's own handlers, say) come back when
/// it is dropped. A stop request left over from an earlier run is cleared first.
/// What a library caller uses around a run; the command installs for good ([`install`]).
#[must_use = "the handlers are restored when the guard is dropped"]
pub struct ScopedHandlers {
    #[cfg(unix)]
    previous: [(i32, libc::sigaction); 2],
}

impl ScopedHandlers {
    /// Installs the handlers, keeping the previous ones.
    pub fn install() -> Self {
        clear();
        #[cfg(unix)]
        {
            let mut previous = [
                (libc::SIGINT, unsafe_zeroed()),
                (libc::SIGTERM, unsafe_zeroed()),
            ];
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
