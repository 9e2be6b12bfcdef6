//! Ctrl-C, SIGTERM and SIGKILL of the processes that run others as children (the drivers
//! `standoff scale` and `standoff mc`, and for SIGKILL also the launcher): the children go
//! with them.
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
//! [`crate::cli::Exit::Interrupted`].
//!
//! A SIGKILL cannot be caught, so every child we spawn also asks the kernel for a SIGTERM when
//! its parent dies ([`die_with_me`] on the spawning side, [`follow_parent`] in the child): a
//! launcher or driver killed outright still takes its processes along, and they shut down as
//! on any SIGTERM. The kernel ties that signal to the thread that spawned the child; ours spawn
//! from a thread that outlives its children (the main thread, or a Monte Carlo worker that
//! waits for its run). Roles started by hand have no such parent and are left alone.

use std::collections::BTreeSet;
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};

use anyhow::{Context as _, Result};
use nix::sys::signal::{SigSet, Signal, kill, raise};
use nix::unistd::{Pid, getppid};

/// The variable through which a spawner of ours tells its child its own pid ([`die_with_me`]).
pub const PARENT_ENV: &str = "STANDOFF_PARENT_PID";

/// Makes the process `cmd` starts end (SIGTERM) when this one dies, of whatever cause. Each
/// spawner sets its own pid, so a grandchild follows its own parent, not an inherited one.
pub fn die_with_me(cmd: &mut Command) -> &mut Command {
    cmd.env(PARENT_ENV, std::process::id().to_string())
}

/// In a process started with [`die_with_me`]: asks the kernel for SIGTERM when the parent dies,
/// and raises it at once if the parent died before that (a role then shuts down at its first
/// wait; a tool ends). Without the variable (started by hand) it does nothing.
///
/// # Errors
/// When the kernel refuses the request.
pub fn follow_parent() -> Result<()> {
    let Some(parent) = std::env::var(PARENT_ENV).ok().and_then(|v| v.parse::<i32>().ok()) else {
        return Ok(());
    };
    nix::sys::prctl::set_pdeathsig(Signal::SIGTERM).context("asking for a signal at the parent's death")?;
    if getppid().as_raw() != parent {
        raise(Signal::SIGTERM).context("raising SIGTERM for a parent already gone")?;
    }
    Ok(())
}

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
                standoff_protocol::elog!(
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
