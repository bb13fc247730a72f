//! How `ngp train` ends when it does not end well: Ctrl-C (SIGINT) or
//! SIGTERM stops training at the next step, the final snapshot is written
//! (atomically, as always) and the run exits non-zero with a line saying
//! where the snapshot is; a second signal exits at once. A diverged run (or
//! any failed one) says which snapshot, if any, is kept; an output folder
//! it created and left empty is removed.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};

use anyhow::{Context, Result};
use ngp::core::progress::Budget;

/// Set by the first SIGINT or SIGTERM.
static STOP: AtomicBool = AtomicBool::new(false);
/// The signal that set [`STOP`].
static SIGNAL: AtomicI32 = AtomicI32::new(0);

/// Sets [`STOP`] and prints `msg`; a second signal exits at once.
#[cfg(unix)]
fn stop_on(sig: libc::c_int, msg: &[u8]) {
    if STOP.swap(true, Ordering::SeqCst) {
        // SAFETY: _exit is async-signal-safe; a second signal means "now".
        unsafe { libc::_exit(128 + sig) };
    }
    SIGNAL.store(sig, Ordering::SeqCst);
    // SAFETY: write(2) is async-signal-safe and `msg` outlives the call.
    unsafe { libc::write(2, msg.as_ptr().cast(), msg.len()) };
}

#[cfg(unix)]
extern "C" fn on_signal(sig: libc::c_int) {
    stop_on(sig, b"\ninterrupted: stopping after this step and writing the snapshot (again to quit at once)\n");
}

#[cfg(unix)]
extern "C" fn on_process_signal(sig: libc::c_int) {
    stop_on(sig, b"\ninterrupted: stopping COLMAP and removing the partial scene (again to quit at once)\n");
}

/// Installs `handler` for SIGINT and SIGTERM.
#[cfg(unix)]
fn install(handler: extern "C" fn(libc::c_int)) {
    // SAFETY: the handlers only touch atomics and call async-signal-safe functions.
    unsafe {
        libc::signal(libc::SIGINT, handler as *const () as libc::sighandler_t);
        libc::signal(libc::SIGTERM, handler as *const () as libc::sighandler_t);
    }
}

/// Installs the SIGINT and SIGTERM handlers and ties `budget` to them.
pub fn watch(budget: Budget) -> Budget {
    #[cfg(unix)]
    install(on_signal);
    Budget { stop: Some(&STOP), ..budget }
}

/// Installs the handlers for `ngp process`; the flag they set.
pub fn watch_process() -> &'static AtomicBool {
    #[cfg(unix)]
    install(on_process_signal);
    &STOP
}

/// A run stopped by a signal, its final snapshot written.
#[derive(Debug)]
pub struct Interrupted {
    pub step: u32,
    pub snapshot: PathBuf,
    /// The signal's number (the exit code is 128 + it, as a shell's).
    pub signal: i32,
}

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "interrupted at step {}; the snapshot is in {}", self.step, self.snapshot.display())
    }
}

impl std::error::Error for Interrupted {}

/// `Err(Interrupted)` when a signal stopped training (after `step` steps,
/// with the snapshot written to `snapshot`), else `Ok`.
pub fn check(step: u32, snapshot: &Path) -> Result<()> {
    if STOP.load(Ordering::SeqCst) {
        let signal = SIGNAL.load(Ordering::SeqCst);
        return Err(Interrupted { step, snapshot: snapshot.into(), signal }.into());
    }
    Ok(())
}

/// The process exit code of an error: 128 + the signal for an interrupted run.
pub fn exit_code(e: &anyhow::Error) -> u8 {
    e.downcast_ref::<Interrupted>().map_or(1, |i| (128 + i.signal).clamp(1, 255) as u8)
}

/// The output folder of a training run, and what it held at the start.
pub struct OutDir {
    pub path: PathBuf,
    created: bool,
}

impl OutDir {
    /// Creates `path` (and its parents) if needed.
    pub fn create(path: &Path) -> Result<Self> {
        let created = !path.exists();
        std::fs::create_dir_all(path).with_context(|| format!("{}: cannot create output folder", path.display()))?;
        Ok(Self { path: path.into(), created })
    }

    /// The error of a failed run, saying what became of the snapshot: the
    /// last one written (`saved_at`: its step) is kept, or none was written.
    pub fn failed(&self, e: anyhow::Error, snapshot: &Path, saved_at: Option<u32>) -> anyhow::Error {
        match saved_at {
            Some(step) => anyhow::anyhow!("{e:#}; the last good snapshot {} (step {step}) is kept", snapshot.display()),
            None => anyhow::anyhow!("{e:#}; no snapshot was written"),
        }
    }
}

/// A folder this run created and left empty (it failed before writing
/// anything) is removed; a successful run always leaves files in it.
impl Drop for OutDir {
    fn drop(&mut self) {
        if self.created {
            // Fails, as it should, when the folder is not empty.
            let _ = std::fs::remove_dir(&self.path);
        }
    }
}
