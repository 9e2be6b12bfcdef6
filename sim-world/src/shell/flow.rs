//! Flow control: the world keeps the estimator and the recorder within their windows, so no
//! tick, information or telemetry sample is overwritten before they read it. A dead, stopped
//! or silent partner is not waited for ([`crate::membership::Membership`] decides).

use std::time::{Duration, Instant};

use standoff_protocol::service::{self, Wake};

use super::Shell;
use crate::physics::Physics;

impl<P: Physics> Shell<P> {
    pub(super) fn drain_progress(&mut self) {
        while let Ok(Some(m)) = self.p.progress.receive() {
            self.recorder_step = self.recorder_step.max(Some(m.step));
        }
    }

    /// Keeps the estimator within a few steps of the world, so that its tick and information
    /// buffers never overflow (it is not on the agents' critical path, so on 2 shared cores it
    /// would otherwise drift behind). A dead, stopped or silent estimator is not waited for.
    fn estimator_flow(&mut self) -> bool {
        self.estimator_within(3)
    }

    /// Waits until the estimator's track is less than `window` steps behind the world (0:
    /// caught up, the end of a run), unless it is dead, stopped or silent.
    pub(super) fn estimator_within(&mut self, window: u64) -> bool {
        if !self.members.estimator_live() {
            return true;
        }
        let k = self.world.step();
        let t0 = Instant::now();
        loop {
            while let Ok(Some(t)) = self.p.track.receive() {
                self.estimator_step = self.estimator_step.max(Some(t.step));
            }
            if service::within_window(self.estimator_step, k, window) {
                return true;
            }
            if t0.elapsed() > self.deadline {
                let actions = self.members.estimator_silent();
                self.execute_all(actions);
                return true;
            }
            let before = Instant::now();
            match self.p.flow.wait(Duration::from_millis(100)) {
                Wake::Terminate => return false,
                Wake::Notified => {}
                // Only real silence (or a cleaned-up dead notifier) is worth a node listing.
                w if w == Wake::PeerDied || before.elapsed() >= Duration::from_millis(100) => {
                    if let Some(pid) = self.members.estimator_pid()
                        && service::pid_has_dead_node(&self.run, pid).unwrap_or(false)
                    {
                        let actions = self.members.estimator_died();
                        self.execute_all(actions);
                        return true;
                    }
                }
                _ => {}
            }
        }
    }

    /// Whether the recorder the world waits for died: checked at most once per
    /// [`RecorderWatch::EVERY`](crate::membership::RecorderWatch) (`run_t0` is the run's
    /// start). A dead one is lost ([`crate::membership::Membership::recorder_died`]) and the
    /// run stops.
    pub(super) fn watch_recorder(&mut self, run_t0: Instant) -> bool {
        if let Some(pid) = self.members.recorder_to_probe()
            && self.recorder_watch.due(run_t0.elapsed())
            && service::pid_has_dead_node(&self.run, pid).unwrap_or(false)
        {
            let actions = self.members.recorder_died(self.world.step());
            self.execute_all(actions);
        }
        self.members.recorder_lost()
    }

    /// Keeps the recorder within its window so that no telemetry sample is overwritten. A
    /// recorder found dead meanwhile is lost (the caller stops the run).
    pub(super) fn flow_control(&mut self) -> bool {
        if !self.estimator_flow() {
            return false;
        }
        if !self.members.recorder_live() {
            return true;
        }
        let window = self.recorder_window;
        let k = self.world.step();
        self.drain_progress();
        if !service::within_window(self.recorder_step, k, window) {
            // It may be asleep with rows to read (it is woken only every few steps).
            self.p.wake_recorder.wake();
        }
        while !service::within_window(self.recorder_step, k, window) {
            let before = Instant::now();
            let wake = self.p.flow.wait(Duration::from_millis(100));
            if wake == Wake::Terminate || service::termination_requested() {
                return false;
            }
            self.drain_progress();
            let silent = wake == Wake::PeerDied || before.elapsed() >= Duration::from_millis(100);
            if silent
                && let Some(pid) = self.members.recorder_pid()
                && service::pid_has_dead_node(&self.run, pid).unwrap_or(false)
            {
                let actions = self.members.recorder_died(k);
                self.execute_all(actions);
                return true;
            }
        }
        true
    }
}
