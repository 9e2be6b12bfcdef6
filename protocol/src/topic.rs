//! The run's publish-subscribe services as typed constants: each [`Topic`] names its service,
//! its message type and its shape ([`spec`]), so that every role opens a port in one call
//! (`topic::TICK.subscriber(&node, &run, &qos)?`) and no two roles can disagree on a type, a
//! limit or a name.
//!
//! Invariants: a topic's shape is a function of the [`Qos`] alone (as [`crate::service`]
//! requires of every service); the service is opened through `open_pubsub`,
//! which retries iceoryx2's transient states. Deliberately not here: what a role does with its
//! ports.

use std::borrow::Cow;
use std::marker::PhantomData;

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{Node, ZeroCopySend};

use crate::msg::{Hello, Info, Obs, Progress, State, SupervisorRequest, TelemetryRow, Tick, Track, WorldEvent};

use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;

use crate::service::{Ipc, Qos, RunId, ServiceError, names, open_with_retry, service_name};

/// Shape of one publish-subscribe service.
#[derive(Debug, Clone, Copy)]
pub struct PubSubSpec {
    /// Maximum publishers.
    pub publishers: usize,
    /// Maximum subscribers.
    pub subscribers: usize,
    /// Per-connection buffer (samples a subscriber may have pending from one publisher).
    pub buffer: usize,
    /// Samples kept for late joiners.
    pub history: usize,
}

macro_rules! open_pubsub_impl {
    ($node:expr, $run:expr, $name:expr, $spec:expr, $qos:expr, $ty:ty) => {{
        let sname = service_name($name)?;
        open_with_retry($run, $name, || {
            $node
                .service_builder(&sname)
                .publish_subscribe::<$ty>()
                .max_publishers($spec.publishers)
                .max_subscribers($spec.subscribers)
                .max_nodes($qos.nodes)
                .subscriber_max_buffer_size($spec.buffer)
                .subscriber_max_borrowed_samples(2)
                .history_size($spec.history)
                .enable_safe_overflow(true)
                .open_or_create()
        })
    }};
}

/// Opens (or creates) a publish-subscribe service of fixed-size messages with exactly the given
/// shape, retrying the transient states iceoryx2 reports while a concurrent dead-node cleanup
/// runs (iceoryx2 #1578).
///
/// # Errors
/// [`ServiceError::Open`] when the service cannot be opened or created within ~2 s.
pub(crate) fn open_pubsub<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<Ipc>,
    run: &RunId,
    name: &str,
    spec: PubSubSpec,
    qos: &Qos,
) -> Result<PubSubFactory<Ipc, T, ()>, ServiceError> {
    open_pubsub_impl!(node, run, name, spec, qos, T)
}

/// Like [`open_pubsub`] for variable-length slices of `T` (telemetry rows, scenario bytes).
///
/// # Errors
/// [`ServiceError::Open`] when the service cannot be opened or created within ~2 s.
pub(crate) fn open_pubsub_slice<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<Ipc>,
    run: &RunId,
    name: &str,
    spec: PubSubSpec,
    qos: &Qos,
) -> Result<PubSubFactory<Ipc, [T], ()>, ServiceError> {
    open_pubsub_impl!(node, run, name, spec, qos, [T])
}

/// The shape of each of the run's services.
pub mod spec {
    use super::{PubSubSpec, Qos};

    /// The scenario blob: one publisher (the world; a restarted world may take a second slot),
    /// history 1.
    pub fn scenario(q: &Qos) -> PubSubSpec {
        PubSubSpec {
            publishers: 2,
            subscribers: q.slots,
            buffer: 2,
            history: 1,
        }
    }
    /// World clock: one publisher, everyone subscribes.
    pub fn tick(q: &Qos) -> PubSubSpec {
        PubSubSpec {
            publishers: 2,
            subscribers: q.slots,
            buffer: q.tick_buffer(),
            history: 0,
        }
    }
    /// One agent's observations: the world publishes, that agent (and its restarts, a tool) read.
    pub fn obs(_q: &Qos) -> PubSubSpec {
        PubSubSpec {
            publishers: 2,
            subscribers: 6,
            buffer: 8,
            history: 0,
        }
    }
    /// Measurement information uplink: every agent publishes; the world reads (and a tool or
    /// a test's relay).
    pub fn info(q: &Qos) -> PubSubSpec {
        PubSubSpec {
            publishers: q.slots,
            subscribers: 4,
            buffer: 8,
            history: 0,
        }
    }
    /// Agent answers uplink: every agent publishes; the world reads.
    pub fn state(q: &Qos) -> PubSubSpec {
        PubSubSpec {
            publishers: q.slots,
            subscribers: 4,
            buffer: 8,
            history: 0,
        }
    }
    /// A relay of one kind ([`super::names::INFO_RELAY`], [`super::names::STATE_RELAY`]): the
    /// world publishes one slice of at most [`Qos::relay_capacity`] messages per step; agents
    /// and estimator read. The buffer covers the estimator's lag (the world keeps it within 3
    /// steps) with room to spare.
    pub fn relay(q: &Qos) -> PubSubSpec {
        PubSubSpec {
            publishers: 2,
            subscribers: q.slots,
            buffer: 6,
            history: 0,
        }
    }
    /// Announcements to the world.
    pub fn hello(q: &Qos) -> PubSubSpec {
        PubSubSpec {
            publishers: q.slots,
            subscribers: 4,
            buffer: 16,
            history: 0,
        }
    }
    /// Telemetry rows: the world publishes one slice per step; the recorder (and a tool) read.
    pub fn telemetry(q: &Qos) -> PubSubSpec {
        PubSubSpec {
            publishers: 2,
            subscribers: 4,
            buffer: q.telemetry_buffer(),
            history: 0,
        }
    }
    /// World events: rare, never to be lost.
    pub fn events(q: &Qos) -> PubSubSpec {
        PubSubSpec {
            publishers: 2,
            subscribers: 6,
            buffer: q.telemetry_buffer(),
            history: 0,
        }
    }
    /// Estimator track.
    pub fn track(q: &Qos) -> PubSubSpec {
        PubSubSpec {
            publishers: 4,
            subscribers: 6,
            buffer: q.telemetry_buffer(),
            history: 0,
        }
    }
    /// Recorder progress.
    pub fn progress(_q: &Qos) -> PubSubSpec {
        PubSubSpec {
            publishers: 4,
            subscribers: 4,
            buffer: 8,
            history: 0,
        }
    }
    /// Supervisor requests.
    pub fn supervisor(_q: &Qos) -> PubSubSpec {
        PubSubSpec {
            publishers: 2,
            subscribers: 4,
            buffer: 16,
            history: 0,
        }
    }
}

/// One publish-subscribe service of the run: its name under the run's prefix, its payload
/// type `T` (a message, or a slice `[M]` of messages) and its shape.
pub struct Topic<T: ?Sized> {
    name: Cow<'static, str>,
    spec: fn(&Qos) -> PubSubSpec,
    payload: PhantomData<fn() -> Box<T>>,
}

impl<T: ?Sized> Topic<T> {
    /// The topic `name` with the shape `spec`.
    pub const fn new(name: &'static str, spec: fn(&Qos) -> PubSubSpec) -> Self {
        Self {
            name: Cow::Borrowed(name),
            spec,
            payload: PhantomData,
        }
    }

    /// The service's name under the run's prefix.
    pub fn name(&self) -> &str {
        &self.name
    }

    fn port_error<E: std::fmt::Debug>(&self, what: &'static str) -> impl Fn(E) -> ServiceError + '_ {
        move |e| ServiceError::Port {
            service: format!("{} ({what})", self.name),
            reason: format!("{e:?}"),
        }
    }
}

impl<T: std::fmt::Debug + ZeroCopySend + 'static> Topic<T> {
    /// A publisher of one message per sample.
    ///
    /// # Errors
    /// [`ServiceError`] when the service or the port cannot be opened.
    pub fn publisher(&self, node: &Node<Ipc>, run: &RunId, qos: &Qos) -> Result<Publisher<Ipc, T, ()>, ServiceError> {
        open_pubsub::<T>(node, run, &self.name, (self.spec)(qos), qos)?
            .publisher_builder()
            .create()
            .map_err(self.port_error("publisher"))
    }

    /// A subscriber with the service's buffer.
    ///
    /// # Errors
    /// [`ServiceError`] when the service or the port cannot be opened.
    pub fn subscriber(&self, node: &Node<Ipc>, run: &RunId, qos: &Qos) -> Result<Subscriber<Ipc, T, ()>, ServiceError> {
        open_pubsub::<T>(node, run, &self.name, (self.spec)(qos), qos)?
            .subscriber_builder()
            .create()
            .map_err(self.port_error("subscriber"))
    }

    /// A subscriber that may hold `buffer` samples per publisher (at most the service's).
    ///
    /// # Errors
    /// [`ServiceError`] when the service or the port cannot be opened.
    pub fn subscriber_buffered(
        &self,
        node: &Node<Ipc>,
        run: &RunId,
        qos: &Qos,
        buffer: usize,
    ) -> Result<Subscriber<Ipc, T, ()>, ServiceError> {
        open_pubsub::<T>(node, run, &self.name, (self.spec)(qos), qos)?
            .subscriber_builder()
            .buffer_size(buffer)
            .create()
            .map_err(self.port_error("subscriber"))
    }
}

impl<M: std::fmt::Debug + ZeroCopySend + 'static> Topic<[M]> {
    /// A publisher of slices of up to `max_len` messages.
    ///
    /// # Errors
    /// [`ServiceError`] when the service or the port cannot be opened.
    pub fn publisher(
        &self,
        node: &Node<Ipc>,
        run: &RunId,
        qos: &Qos,
        max_len: usize,
    ) -> Result<Publisher<Ipc, [M], ()>, ServiceError> {
        open_pubsub_slice::<M>(node, run, &self.name, (self.spec)(qos), qos)?
            .publisher_builder()
            .initial_max_slice_len(max_len)
            .create()
            .map_err(self.port_error("publisher"))
    }

    /// A subscriber with the service's buffer.
    ///
    /// # Errors
    /// [`ServiceError`] when the service or the port cannot be opened.
    pub fn subscriber(
        &self,
        node: &Node<Ipc>,
        run: &RunId,
        qos: &Qos,
    ) -> Result<Subscriber<Ipc, [M], ()>, ServiceError> {
        open_pubsub_slice::<M>(node, run, &self.name, (self.spec)(qos), qos)?
            .subscriber_builder()
            .create()
            .map_err(self.port_error("subscriber"))
    }

    /// A subscriber that also receives up to `history` slices published before it connected
    /// (at most the service's history: the scenario blob for a role that starts late).
    ///
    /// # Errors
    /// [`ServiceError`] when the service or the port cannot be opened.
    pub fn subscriber_with_history(
        &self,
        node: &Node<Ipc>,
        run: &RunId,
        qos: &Qos,
        history: usize,
    ) -> Result<Subscriber<Ipc, [M], ()>, ServiceError> {
        open_pubsub_slice::<M>(node, run, &self.name, (self.spec)(qos), qos)?
            .subscriber_builder()
            .history_request(history)
            .create()
            .map_err(self.port_error("subscriber"))
    }

    /// A subscriber that may hold `buffer` slices per publisher (at most the service's).
    ///
    /// # Errors
    /// [`ServiceError`] when the service or the port cannot be opened.
    pub fn subscriber_buffered(
        &self,
        node: &Node<Ipc>,
        run: &RunId,
        qos: &Qos,
        buffer: usize,
    ) -> Result<Subscriber<Ipc, [M], ()>, ServiceError> {
        open_pubsub_slice::<M>(node, run, &self.name, (self.spec)(qos), qos)?
            .subscriber_builder()
            .buffer_size(buffer)
            .create()
            .map_err(self.port_error("subscriber"))
    }
}

/// The scenario blob the world publishes (bincode, versioned: [`crate::scenario`]).
pub const SCENARIO: Topic<[u8]> = Topic::new(names::SCENARIO, spec::scenario);
/// The world's clock.
pub const TICK: Topic<Tick> = Topic::new(names::TICK, spec::tick);
/// The agents' information uplink (the world alone reads).
pub const INFO: Topic<Info> = Topic::new(names::INFO, spec::info);
/// The agents' answers uplink (the world alone reads).
pub const STATE: Topic<State> = Topic::new(names::STATE, spec::state);
/// The world's relay of every `Info` of a half-step, one slice.
pub const INFO_RELAY: Topic<[Info]> = Topic::new(names::INFO_RELAY, spec::relay);
/// The world's relay of every `State` of a half-step, one slice.
pub const STATE_RELAY: Topic<[State]> = Topic::new(names::STATE_RELAY, spec::relay);
/// Announcements to the world.
pub const HELLO: Topic<Hello> = Topic::new(names::HELLO, spec::hello);
/// One telemetry slice per step, for the recorder.
pub const TELEMETRY: Topic<[TelemetryRow]> = Topic::new(names::TELEMETRY, spec::telemetry);
/// The world's events (faults, losses, rejoins).
pub const EVENTS: Topic<WorldEvent> = Topic::new(names::EVENTS, spec::events);
/// The estimator's track.
pub const TRACK: Topic<Track> = Topic::new(names::TRACK, spec::track);
/// The recorder's progress, for the world's flow control.
pub const PROGRESS: Topic<Progress> = Topic::new(names::PROGRESS, spec::progress);
/// Requests to the launcher (restart an agent).
pub const SUPERVISOR: Topic<SupervisorRequest> = Topic::new(names::SUPERVISOR, spec::supervisor);

/// Agent `i`'s observations, from the world.
pub fn obs(i: u32) -> Topic<Obs> {
    Topic {
        name: Cow::Owned(names::obs(i)),
        spec: spec::obs,
        payload: PhantomData,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_topic_has_its_service_name() {
        assert_eq!(TICK.name(), names::TICK);
        assert_eq!(INFO_RELAY.name(), names::INFO_RELAY);
        assert_eq!(obs(3).name(), names::obs(3));
    }
}
