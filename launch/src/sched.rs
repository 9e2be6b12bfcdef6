//! The scheduling policy each role asks the kernel for (Linux `sched(7)`).
//!
//! With N + 4 processes on 2 cores the lockstep barrier is dominated by wake-ups. Under the
//! default policy every wake-up may preempt whatever runs: an agent woken by the world's tick
//! preempts a peer that is still computing, and so on, N times per half-step. The roles
//! therefore choose:
//! - agents (and the IPC floor's agents, so that the floor keeps the swarm's pattern):
//!   `SCHED_BATCH`: the same fair share (niceness unchanged), but a wake-up does not preempt a
//!   running process, so each agent runs its half-step to the end;
//! - the recorder: `SCHED_IDLE` from its first tick on (`recorder::run`; its start-up keeps the
//!   default, which a busy machine cannot starve past the world's start-up limit): it runs on
//!   CPU time nobody else wants (the lockstep leaves plenty: every barrier idles a core for a
//!   moment), and flow control (the world waits when it is 64 steps behind, which frees the
//!   cores) guarantees it still gets every row;
//! - world and estimator keep the default: the world is the barrier everybody waits for, and
//!   the estimator must stay within 3 steps of it.
//!
//! Measured with `standoff scale` with and without them (docs/performance.md): the 32-agent
//! swarm 596-604 steps/s with the default policy, 775-882 with these. Neither needs privileges. Set
//! `STANDOFF_SCHED=default` in the environment to keep the default policy everywhere (for
//! comparisons); a refusal by the kernel is reported and otherwise ignored.
#![allow(unsafe_code)]

/// A policy a role asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Policy {
    /// `SCHED_BATCH`: fair share, no wake-up preemption.
    Batch,
    /// `SCHED_IDLE`: only otherwise idle CPU time.
    Idle,
}

/// Environment variable that turns the policies off (`default`).
pub const ENV: &str = "STANDOFF_SCHED";

/// Puts the calling process (all roles are single-threaded) under `policy`, unless
/// [`ENV`]` = default`. Returns whether the policy is in force.
pub fn apply(policy: Policy, role: &str) -> bool {
    if std::env::var(ENV).is_ok_and(|v| v == "default") {
        return false;
    }
    let code = match policy {
        Policy::Batch => nix::libc::SCHED_BATCH,
        Policy::Idle => nix::libc::SCHED_IDLE,
    };
    let param = nix::libc::sched_param { sched_priority: 0 };
    // SAFETY: `sched_setscheduler` reads the `sched_param` behind the pointer, which points to
    // a live, initialised local; pid 0 is the calling thread. No memory is shared or retained.
    let rc = unsafe { nix::libc::sched_setscheduler(0, code, &param) };
    if rc != 0 {
        standoff_protocol::elog!(
            "{role}: scheduling policy {policy:?} refused ({}); keeping the default",
            std::io::Error::last_os_error()
        );
        return false;
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn batch_is_granted_without_privileges_in_a_child_thread() {
        // A thread of its own, so the test runner's other threads keep their policy.
        let granted = std::thread::spawn(|| apply(Policy::Batch, "test")).join().unwrap();
        if std::env::var(ENV).is_ok_and(|v| v == "default") {
            assert!(!granted);
        } else {
            assert!(granted, "SCHED_BATCH needs no privileges");
        }
    }
}
