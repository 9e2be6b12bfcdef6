//! The messages, bytes and wake-ups of one lockstep step of each mode, from the design (a model
//! that `docs/performance.md` derives; nothing here is counted at run time). `scale.csv`'s
//! `model_*` columns come from here.

use standoff_protocol::msg::{Info, Obs, State, TelemetryRow, Tick, Track};

use super::Mode;

/// Messages of one lockstep step, from the design (not counted at run time).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Traffic {
    /// Samples published per step.
    pub msgs: u64,
    /// Payload bytes published per step (`size_of` of the wire structs; iceoryx2's per-sample
    /// header is not included).
    pub bytes: u64,
    /// Samples received per step (a broadcast sample counts once per subscriber).
    pub deliveries: u64,
    /// Payload bytes received per step.
    pub delivered_bytes: u64,
    /// Event notifications sent per step (`Notifier::notify` calls).
    pub notifications: u64,
    /// Listener wake-ups those notifications cause per step (one datagram per listener).
    pub wakeups: u64,
}

/// The traffic of one step of `mode` with `n` agents at `[comms] latency` `latency`, from the
/// design (a model, not counted at run time; `docs/performance.md` derives it):
///
/// - `swarm` and `ipc_floor`, latency 1 (one wake-up per agent and step): the world publishes
///   N `Obs`, one STEP `Tick`, the state relay of the step before and one telemetry slice;
///   every agent publishes one `State` (its `Info` inside: one packet per robot and step); the
///   estimator one `Track`: 2N + 4 samples. The tick reaches N agents, the estimator, the
///   recorder and the launcher, the uplink the world, the relay N agents and the estimator, the
///   track world and recorder: 4N + 7 deliveries. The STEP tick wakes the swarm (N agents +
///   estimator) once; every agent notifies the world once, the estimator the flow channel
///   once: N + 2 notifications, 2N + 2 wake-ups: the bare barrier's, plus the estimator's.
/// - `swarm` and `ipc_floor`, latency 0 (the same roles, the null step's messages as large): the world
///   publishes N `Obs`, 2 `Tick`s (MEASURE, FUSE), the two relay slices (every `Info`, every
///   `State` of the step) and one telemetry slice of N `TelemetryRow`s; every agent publishes
///   one `Info` and one `State` on the uplink; the estimator one `Track`: 3N + 6 samples. Ticks
///   reach N agents, the estimator, the recorder and the launcher; the uplink reaches the world
///   only; each relay reaches N agents and the estimator; the track reaches world and recorder:
///   7N + 11 deliveries. The world wakes the swarm (N agents + estimator listen) once, at FUSE,
///   and each agent alone once, with its next observation; the MEASURE tick wakes nobody (a
///   steady step without degraded agents); every agent notifies the world twice, the estimator
///   the world's flow channel once: 3N + 2 notifications, 4N + 2 wake-ups. Only what happens
///   every step is counted: the recorder reads in batches, so its `Progress` sample and
///   notification, and the world's wake-up of it, come once every `Qos::recorder_wake_every`
///   steps (16) and are left out.
/// - `ipc_barrier`: one tick to N agents, one `State` from each to the world: N + 1 samples, 2N
///   deliveries; N + 1 notifications, which send 2N datagrams (the tick's to N listeners, and
///   each answer's to the world's).
/// - `compute_floor`: nothing crosses a process boundary.
pub fn traffic(mode: Mode, n: u64, latency: u32) -> Traffic {
    let sz = |s: usize| s as u64;
    let (obs, tick, info, state) = (
        sz(size_of::<Obs>()),
        sz(size_of::<Tick>()),
        sz(size_of::<Info>()),
        sz(size_of::<State>()),
    );
    match mode {
        Mode::Swarm | Mode::IpcFloor if latency > 0 => {
            let (row, track) = (sz(size_of::<TelemetryRow>()), sz(size_of::<Track>()));
            let tick_subs = n + 3;
            let relay_subs = n + 1;
            Traffic {
                msgs: 2 * n + 4,
                bytes: n * obs + tick + 2 * n * state + n * row + track,
                deliveries: n + tick_subs + n + relay_subs + 1 + 2,
                delivered_bytes: n * obs + tick_subs * tick + n * state + relay_subs * n * state + n * row + 2 * track,
                // The STEP tick's fan-out, each agent's one answer, the estimator's track.
                notifications: 1 + n + 1,
                wakeups: (n + 1) + n + 1,
            }
        }
        Mode::Swarm | Mode::IpcFloor => {
            let (row, track) = (sz(size_of::<TelemetryRow>()), sz(size_of::<Track>()));
            let tick_subs = n + 3;
            let relay_subs = n + 1;
            Traffic {
                msgs: 3 * n + 6,
                bytes: n * obs + 2 * tick + 2 * n * (info + state) + n * row + track,
                deliveries: n + 2 * tick_subs + 2 * n + 2 * relay_subs + 1 + 2,
                delivered_bytes: n * obs
                    + 2 * tick_subs * tick
                    + n * (info + state)
                    + relay_subs * n * (info + state)
                    + n * row
                    + 2 * track,
                // The FUSE tick's fan-out, N single wake-ups, the agents' two answers, the
                // estimator's track.
                notifications: 1 + n + 2 * n + 1,
                wakeups: (n + 1) + n + 2 * n + 1,
            }
        }
        Mode::IpcBarrier => Traffic {
            msgs: n + 1,
            bytes: tick + n * state,
            deliveries: 2 * n,
            delivered_bytes: n * tick + n * state,
            notifications: 1 + n,
            wakeups: 2 * n,
        },
        Mode::ComputeFloor => Traffic::default(),
    }
}
#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn traffic_counts_follow_the_design() {
        // Counted by hand for 4 agents: 4 Obs + 2 Ticks + 2 relays + 8 uplink + telemetry + track;
        // deliveries 4 + 2 x 7 + 8 + 2 x 5 + 1 + 2; notifications 1 FUSE tick + 4 single
        // wake-ups + 8 answers + 1 track.
        let t = traffic(Mode::Swarm, 4, 0);
        assert_eq!(t.msgs, 18);
        assert_eq!(t.deliveries, 39);
        assert_eq!(t.notifications, 14);
        assert_eq!(t.wakeups, 5 + 4 + 8 + 1);
        // Through the world's relay the swarm (and its floor) grows with N.
        assert!(traffic(Mode::Swarm, 64, 0).deliveries < 8 * traffic(Mode::Swarm, 8, 0).deliveries);
        // The null step carries exactly the swarm's messages.
        assert_eq!(traffic(Mode::IpcFloor, 64, 0), traffic(Mode::Swarm, 64, 0));
        assert_eq!(traffic(Mode::ComputeFloor, 64, 1), Traffic::default());
        // Latency 1, counted by hand for 4 agents: 4 Obs + 1 Tick + 1 relay + 4 uplink +
        // telemetry + track; deliveries 4 + 7 + 4 + 5 + 1 + 2; 1 STEP tick + 4 answers + 1
        // track notifications, which wake 5 + 4 + 1 listeners.
        let one = traffic(Mode::Swarm, 4, 1);
        assert_eq!(
            (one.msgs, one.deliveries, one.notifications, one.wakeups),
            (12, 23, 6, 10)
        );
        // The bare barrier: one tick to every agent, one answer from each.
        let bb = traffic(Mode::IpcBarrier, 4, 1);
        assert_eq!(bb, traffic(Mode::IpcBarrier, 4, 0));
        assert_eq!((bb.msgs, bb.deliveries, bb.notifications, bb.wakeups), (5, 8, 5, 8));
        assert_eq!(bb.bytes, (size_of::<Tick>() + 4 * size_of::<State>()) as u64);
    }
}
