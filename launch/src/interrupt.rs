//! Ctrl-C and SIGTERM for the drivers that run whole swarms as children (`standoff scale`,
//! `standoff mc`): the children go with the driver.
//!
//! Without this, a driver killed by SIGTERM (a `timeout`, a job scheduler, `kill`) died at once
//! and left its current run behind: a swarm of up to 67 processes stepping on both cores for
//! the rest of its steps. A terminal's Ctrl-C reaches the children anyway (the whole foreground
//! process group gets SIGINT); a SIGTERM to the driver alone does not.
//!
//! [`Interrupt::install`] blocks SIGINT and SIGTERM in the calling thread, and so in every
//! thread it starts later, and waits for them in a thread of its own (`sigwait`: no handler,
//! no polling). On the first, that thread marks the interrupt and sends SIGCONT and SIGTERM to
//! every child the driver [tracks](Interrupt::track); a child tracked after that is signalled
//! as it is tracked. A spawned process inherits the blocked mask (the standard library does not
//! reset it), so every role unblocks the two signals first thing ([`unblock_termination`]) and
//! shuts down as it does on a Ctrl-C: a `standoff run` stops its roles and writes what it has.
//! The driver then stops starting runs, keeps the results it has, and exits with
//! [`crate::cli::code::INTERRUPTED`].
//!
//! A SIGKILL of the driver cannot be caught: its children then run to their end.

use std::collections::BTreeSet;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};

use anyhow::{Context as _, Result};
use nix::sys::signal::{SigSet, Signal, kill};
use nix::unistd::Pid;

fn termination_signals() -> SigSet {
    let mut set = SigSet::empty();
    set.add(Signal::SIGINT);
    set.add(Signal::SIGTERM);
    set
}

/// Unblocks SIGINT and SIGTERM in this thread, whatever the parent left blocked (a driver's
/// [`Interrupt`], or any supervisor that spawns us with them blocked): every process of ours
/// must be able to hear them. Call it before any other thread starts.
///
/// # Errors
/// When the signal mask cannot be set.
pub fn unblock_termination() -> Result<()> {
    termination_signals()
        .thread_unblock()
        .context("unblocking SIGINT and SIGTERM")
}

/// The driver's interrupt: whether one arrived, and the children it must reach.
#[derive(Debug, Clone)]
pub struct Interrupt {
    inner: Arc<Inner>,
}

#[derive(Debug, Default)]
struct Inner {
    requested: AtomicBool,
    /// Pids of the running children. The signal thread marks the interrupt while holding this
    /// lock, so that a child is either signalled by it or by [`Interrupt::track`].
    children: Mutex<BTreeSet<u32>>,
}

/// Asks a child to stop: SIGCONT first, since a stopped process cannot act on SIGTERM.
fn stop(pid: u32) {
    let pid = Pid::from_raw(pid as i32);
    let _ = kill(pid, Signal::SIGCONT);
    let _ = kill(pid, Signal::SIGTERM);
}

impl Interrupt {
    /// Blocks SIGINT and SIGTERM in this thread (call it before starting any other) and starts
    /// the thread that waits for them.
    ///
    /// # Errors
    /// When the signal mask cannot be set or the thread cannot be started.
    pub fn install() -> Result<Self> {
        let set = termination_signals();
        set.thread_block().context("blocking SIGINT and SIGTERM")?;
        let inner = Arc::new(Inner::default());
        let waiter = Arc::clone(&inner);
        std::thread::Builder::new()
            .name("interrupt".into())
            .spawn(move || {
                // Only the first signal matters; a second finds the children already asked.
                let Ok(sig) = set.wait() else { return };
                let children = waiter.children.lock().unwrap_or_else(PoisonError::into_inner);
                waiter.requested.store(true, Ordering::SeqCst);
                eprintln!(
                    "standoff: {sig:?}: stopping {} child process(es) and keeping the results so far",
                    children.len()
                );
                for &pid in children.iter() {
                    stop(pid);
                }
            })
            .context("starting the interrupt thread")?;
        Ok(Self { inner })
    }

    /// True once SIGINT or SIGTERM arrived.
    pub fn requested(&self) -> bool {
        self.inner.requested.load(Ordering::SeqCst)
    }

    /// Registers a running child; asks it to stop at once if the interrupt already came.
    pub fn track(&self, pid: u32) {
        let mut children = self.inner.children.lock().unwrap_or_else(PoisonError::into_inner);
        children.insert(pid);
        if self.requested() {
            stop(pid);
        }
    }

    /// Forgets a child that was reaped (its pid may be reused).
    pub fn untrack(&self, pid: u32) {
        self.inner
            .children
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .remove(&pid);
    }
}
