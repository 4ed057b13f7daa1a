//! SIGINT / SIGTERM end every command with 130 (the one exit-code table, docs/RELIABILITY.md).
//! For a command that stops gracefully (`train`) the first signal asks it to stop at its next
//! safe point (the trainer: the next episode boundary, where it writes a checkpoint and exits
//! 130); a second one exits at once with 130. The other commands exit at the first signal: their
//! results are committed atomically, so what a stopped one leaves is the previous result. SIGHUP only asks to stop, however often it
//! comes: it is what a sweep's children get when the sweep dies (`PR_SET_PDEATHSIG`), and the
//! kernel sends it again as each of the dying sweep's threads exits. The run directories' commit protocol
//! (`report::rundir`, the trainer's checkpoint order) leaves a resumable run either way.
//!
//! Nothing here is installed unless the CLI asks ([`install`]), so library users and tests keep
//! the default handlers.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};

/// The exit status of a command stopped by a signal (128 + SIGINT, as shells report Ctrl-C).
pub const EXIT_INTERRUPTED: i32 = 130;

static STOP: OnceLock<Arc<AtomicBool>> = OnceLock::new();

/// Installs the handlers for SIGINT, SIGTERM and SIGHUP (once; later calls do nothing).
/// `graceful`: the first SIGINT / SIGTERM only sets [`requested`]; else it exits with 130.
pub fn install(graceful: bool) -> std::io::Result<()> {
    if STOP.get().is_some() {
        return Ok(());
    }
    let flag = Arc::new(AtomicBool::new(false));
    // The shutdown handler exits when its condition is set as the signal arrives: the stop flag
    // (so the second signal exits), or, for the other commands, a condition set from the start.
    let exit_now = if graceful {
        flag.clone()
    } else {
        Arc::new(AtomicBool::new(true))
    };
    #[cfg(unix)]
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        // Registered first, so it sees the flag as it was before this signal: the second
        // signal exits, the first only sets the flag.
        signal_hook::flag::register_conditional_shutdown(sig, EXIT_INTERRUPTED, exit_now.clone())?;
        signal_hook::flag::register(sig, flag.clone())?;
    }
    // Not where SIGHUP is ignored (`nohup acp-gpu train &`): that run must outlive its terminal.
    // A command that does not stop gracefully keeps SIGHUP's default (it ends the command).
    #[cfg(unix)]
    if graceful && !ignored(signal_hook::consts::SIGHUP) {
        signal_hook::flag::register(signal_hook::consts::SIGHUP, flag.clone())?;
    }
    let _ = STOP.set(flag);
    Ok(())
}

/// Whether `sig` is ignored in this process (inherited from the parent, as `nohup` does).
#[cfg(unix)]
fn ignored(sig: i32) -> bool {
    // SAFETY: sigaction with a null new action only reads the current one into `old`.
    unsafe {
        let mut old: libc::sigaction = std::mem::zeroed();
        libc::sigaction(sig, std::ptr::null(), &mut old) == 0 && old.sa_sigaction == libc::SIG_IGN
    }
}

/// Whether a stop was asked for (always false without [`install`]).
pub fn requested() -> bool {
    STOP.get().is_some_and(|f| f.load(Ordering::SeqCst))
}
