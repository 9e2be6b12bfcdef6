//! Where an agent's step goes, part by part, in thread CPU time: a diagnostic compiled in only
//! with the cargo feature `step-profile` (`docs/performance.md` has the command). Without it
//! every function here is an empty inline stub, so the normal build pays nothing; with it each
//! mark is a `clock_gettime(CLOCK_THREAD_CPUTIME_ID)`, a system call on this kind of VM, so the
//! profiled run is slower than a normal one and only its parts' ratios are meaningful.

/// The parts of an agent's step (the IPC floor's agent marks the same parts it has).
#[derive(Debug, Clone, Copy)]
pub enum Part {
    /// Reading the state relay (peers' phases).
    StateRelay = 0,
    /// The own observation, prediction and information.
    Measure = 1,
    /// Sending `Info` and waking the world.
    SendInfo = 2,
    /// Reading and validating the info relay.
    InfoRelay = 3,
    /// `Agent::decide`: fusion, ellipse, phase, guidance.
    Decide = 4,
    /// Sending `State` and waking the world.
    SendState = 5,
}

const NAMES: [&str; 6] = [
    "state relay",
    "measure",
    "send info",
    "info relay",
    "decide",
    "send state",
];

#[cfg(feature = "step-profile")]
mod imp {
    use std::sync::atomic::{AtomicU64, Ordering};

    static NS: [AtomicU64; 6] = [const { AtomicU64::new(0) }; 6];

    pub fn now() -> u64 {
        nix::time::clock_gettime(nix::time::ClockId::CLOCK_THREAD_CPUTIME_ID)
            .map_or(0, |t| t.tv_sec() as u64 * 1_000_000_000 + t.tv_nsec() as u64)
    }

    pub fn add(part: super::Part, since: u64) -> u64 {
        let t = now();
        NS[part as usize].fetch_add(t.saturating_sub(since), Ordering::Relaxed);
        t
    }

    pub fn totals() -> [u64; 6] {
        std::array::from_fn(|i| NS[i].load(Ordering::Relaxed))
    }
}

#[cfg(not(feature = "step-profile"))]
mod imp {
    #[inline(always)]
    pub fn now() -> u64 {
        0
    }

    #[inline(always)]
    pub fn add(_: super::Part, _: u64) -> u64 {
        0
    }

    pub fn totals() -> [u64; 6] {
        [0; 6]
    }
}

/// A mark: the thread's CPU clock, ns (0 without the feature).
#[inline(always)]
pub fn now() -> u64 {
    imp::now()
}

/// Charges the CPU time since `since` to `part`; returns the new mark.
#[inline(always)]
pub fn add(part: Part, since: u64) -> u64 {
    imp::add(part, since)
}

/// With the feature, prints `who`'s CPU time per step and part to standard error (one line,
/// `step-profile WHO steps K: part ns, ...`); without it, nothing.
pub fn report(who: &str, steps: u64) {
    if cfg!(feature = "step-profile") && steps > 0 {
        let parts: Vec<String> = imp::totals()
            .iter()
            .zip(NAMES)
            .map(|(ns, name)| format!("{name} {}", ns / steps))
            .collect();
        // One write, so that the lines of the processes sharing a log do not interleave.
        let line = format!("step-profile {who} steps {steps}: {} (ns per step)\n", parts.join(", "));
        let _ = std::io::Write::write_all(&mut std::io::stderr(), line.as_bytes());
    }
}
