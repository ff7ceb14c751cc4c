//! Typed publishers and subscribers for egoradar topics.

use crate::latency::{self, AgeWindow};
use crate::{now_ns, Pacing};
use anyhow::Result;
use egoradar_types::msg::{HasStream, StreamHeader, FLAG_END_OF_STREAM};
use egoradar_types::topics::{service_name, Delivery, Health, Topic};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use iceoryx2::service::port_factory::PortFactory as _;
use std::cell::{Cell, RefCell};
use std::collections::{HashMap, HashSet};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

const MAX_SUBSCRIBERS: usize = 8;

/// How many samples of a topic a subscriber may hold unread (`buffer`) and the publisher keeps
/// for subscribers that join (`history`, at most the buffer: iceoryx2 delivers it into the
/// buffer). The history is what a restarted consumer takes back; the buffer lets one that
/// stops for a while catch up without loss. Points and poses are small
/// and get seconds of both; a multi-megabyte cube gets under a second and few subscribers,
/// so its shared memory stays bounded (42 samples: 17 MB of wheelchair cubes, 63 MB of
/// IWR1443 ones).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Depth {
    pub buffer: usize,
    pub history: usize,
    pub subscribers: usize,
}

pub fn depth_of(topic: &str) -> Depth {
    let d = |buffer, history, subscribers| Depth {
        buffer,
        history,
        subscribers,
    };
    match topic {
        // 8 frames: 0.8 s of the wheelchair radar (0.4 MB each), 1.6 s of the IWR1443 (1.5 MB):
        // a restart's gap.
        "cube" => d(8, 8, 4),
        "range_azimuth" | "range_doppler" => d(16, 16, MAX_SUBSCRIBERS),
        "config" => d(1, 1, MAX_SUBSCRIBERS),
        "health" => d(16, 0, MAX_SUBSCRIBERS),
        // Points and poses: a few kilobytes (the optimiser's whole trajectory after a loop
        // closure grows its publisher's samples with it); 6.4 s at 10 Hz.
        _ => d(64, 64, MAX_SUBSCRIBERS),
    }
}

/// Topics whose stamps rise message by message, so that a message not newer than the last one
/// taken is a repeat (a restarted producer's or the history's) and is skipped. Not the
/// trajectory (`odom` and `map` share stamps), loop closures (several per frame) or health.
fn time_ordered(topic: &str) -> bool {
    !matches!(topic, "trajectory" | "loop_closure" | "health" | "config")
}

/// Topics whose messages stand for a radar frame and carry its capture time (not the
/// processes' reports or the radar's configuration).
fn carries_frames(topic: &str) -> bool {
    !matches!(topic, "health" | "config")
}

/// Message ages are reported over the last second.
const AGE_WINDOW_NS: u64 = 1_000_000_000;

/// Health has one publisher per process.
const MAX_HEALTH_PUBLISHERS: usize = 32;

/// Event ids on a topic's event service. A new publisher says hello; every subscriber then
/// connects its receiving side and acknowledges, so a lossless producer never sends into a
/// connection its subscriber has not opened yet (iceoryx2 drops those silently).
const EVENT_SAMPLE: usize = 0;
const EVENT_PUBLISHER_HELLO: usize = 1;
const EVENT_SUBSCRIBER_ACK: usize = 2;
/// Subscribers acknowledge an end-of-stream message with this id plus the publisher's id
/// modulo [`END_ACK_IDS`] (event ids stop at 255), so several publishers on one topic can each
/// wait for their own acknowledgements before their process exits and unmaps the samples.
const EVENT_END_ACK_BASE: usize = 16;
const END_ACK_IDS: u128 = 200;
/// How long a finished publisher waits for its subscribers to take the end of stream.
const END_ACK_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(10);

fn end_ack_id(publisher: u128) -> usize {
    EVENT_END_ACK_BASE + (publisher % END_ACK_IDS) as usize
}

/// How long a new publisher waits for existing subscribers to acknowledge.
const HANDSHAKE_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(3);

type Service<T> = PortFactory<ipc::Service, [<T as Topic>::Element], <T as Topic>::Header>;

fn err<E: core::fmt::Debug>(what: String) -> impl FnOnce(E) -> anyhow::Error {
    move |e| anyhow::anyhow!("{what}: {e:?}")
}

/// Open (or create) the publish-subscribe service of topic `T` with the QoS every egoradar
/// participant agrees on, so that whoever comes first creates the same service.
fn open_service<T: Topic>(
    node: &Node<ipc::Service>,
    sensor: &str,
    pacing: Pacing,
) -> Result<Service<T>> {
    let name = service_name(sensor, T::NAME);
    let service_name = ServiceName::new(&name).map_err(err(format!("service name {name}")))?;
    let is_health = T::NAME == Health::NAME;
    let safe_overflow = is_health || T::DELIVERY == Delivery::Latched || pacing == Pacing::Live;
    let depth = depth_of(T::NAME);
    node.service_builder(&service_name)
        .publish_subscribe::<[T::Element]>()
        .user_header::<T::Header>()
        .enable_safe_overflow(safe_overflow)
        .history_size(depth.history)
        .subscriber_max_buffer_size(depth.buffer)
        .subscriber_max_borrowed_samples(2)
        .max_subscribers(depth.subscribers)
        .max_publishers(if is_health { MAX_HEALTH_PUBLISHERS } else { 2 })
        .max_nodes(MAX_HEALTH_PUBLISHERS + MAX_SUBSCRIBERS)
        .open_or_create()
        .map_err(err(format!(
            "cannot open service {name} ({} pacing; a running pipeline with the other pacing uses this domain?)",
            pacing.name()
        )))
}

fn open_event(node: &Node<ipc::Service>, sensor: &str, topic: &str) -> Result<PortFactoryEvent> {
    let name = service_name(sensor, topic);
    let service_name = ServiceName::new(&name).map_err(err(format!("service name {name}")))?;
    node.service_builder(&service_name)
        .event()
        .max_listeners(MAX_SUBSCRIBERS + 2)
        .max_notifiers(MAX_HEALTH_PUBLISHERS)
        .max_nodes(MAX_HEALTH_PUBLISHERS + MAX_SUBSCRIBERS)
        .open_or_create()
        .map_err(err(format!("cannot open event service {name}")))
}

type PortFactoryEvent = iceoryx2::service::port_factory::event::PortFactory<ipc::Service>;

/// Publishes topic `T`: loans the message in shared memory, lets the caller write it in place,
/// sends, and wakes the subscribers. Numbers messages and counts what slow subscribers lost.
pub struct TopicPublisher<T: Topic> {
    _service: Service<T>,
    event: PortFactoryEvent,
    pacing: Pacing,
    publisher: Publisher<ipc::Service, [T::Element], T::Header>,
    notifier: Notifier<ipc::Service>,
    seq: u64,
    /// Deliveries dropped because a subscriber's buffer stayed full past the deadline.
    dropped: Arc<AtomicU64>,
    stalls: Arc<Mutex<Stalls>>,
    /// The most subscribers seen at once (lossless: one missing is waited for).
    most_subscribers: usize,
    /// How old what went out over the last second was (since its frame's capture).
    ages: AgeWindow,
    service: String,
}

/// Lossless delivery's view of slow subscribers (by receiver port id), kept by the
/// backpressure handler during a send.
#[derive(Default)]
struct Stalls {
    /// Let a deadline pass: dropped at once until a send finds room in their buffer.
    stalled: HashSet<u128>,
    /// Found full during the send in progress.
    full_now: HashSet<u128>,
}

impl Stalls {
    /// After a send: a stalled subscriber whose buffer had room has caught up.
    fn settle(&mut self) -> usize {
        let full_now = std::mem::take(&mut self.full_now);
        let before = self.stalled.len();
        self.stalled.retain(|id| full_now.contains(id));
        before - self.stalled.len()
    }
}

impl<T: Topic> TopicPublisher<T> {
    /// `max_elements`: the largest slice expected; the publisher grows beyond it by powers of
    /// two if needed (detections, trajectories), so it is a sizing hint, not a cap.
    pub fn new(
        node: &Node<ipc::Service>,
        sensor: &str,
        pacing: Pacing,
        max_elements: usize,
    ) -> Result<Self> {
        let service = open_service::<T>(node, sensor, pacing)?;
        let event = open_event(node, sensor, T::NAME)?;
        let dropped = Arc::new(AtomicU64::new(0));
        let deadline = match pacing {
            Pacing::Live => std::time::Duration::ZERO,
            Pacing::Lossless { deadline } => deadline,
        };
        let name = service_name(sensor, T::NAME);
        let stalls = Arc::new(Mutex::new(Stalls::default()));
        let handler_stalls = Arc::clone(&stalls);
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(max_elements.max(1))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .max_loaned_samples(2)
            .set_backpressure_handler(move |info: &BackpressureInfo| {
                let mut stalls = handler_stalls.lock().unwrap_or_else(|e| e.into_inner());
                stalls.full_now.insert(info.receiver_port_id);
                // A subscriber that already let a deadline pass is not waited for again until
                // it has made room: a stopped neighbour costs one deadline, not one per frame.
                if stalls.stalled.contains(&info.receiver_port_id) {
                    return BackpressureAction::DiscardData;
                }
                if info.elapsed_time < deadline {
                    drop(stalls);
                    // Waiting on a neighbour is progress: the heartbeat goes on meanwhile.
                    crate::health::mark_progress();
                    // Yield the core to the subscriber we are waiting for.
                    std::thread::yield_now();
                    BackpressureAction::Retry
                } else {
                    stalls.stalled.insert(info.receiver_port_id);
                    BackpressureAction::DiscardData
                }
            })
            .create()
            .map_err(err(format!("cannot create publisher on {name}")))?;
        let notifier = event
            .notifier_builder()
            .create()
            .map_err(err(format!("cannot create notifier on {name}")))?;
        let this = Self {
            _service: service,
            event,
            pacing,
            publisher,
            notifier,
            seq: 0,
            dropped,
            stalls,
            most_subscribers: 0,
            ages: AgeWindow::new(AGE_WINDOW_NS),
            service: name,
        };
        if matches!(pacing, Pacing::Lossless { .. }) {
            this.handshake(&this.event)?;
        }
        Ok(this)
    }

    /// Say hello until every subscriber already on the service has acknowledged (bounded).
    fn handshake(&self, event: &PortFactoryEvent) -> Result<()> {
        let expected = self._service.dynamic_config().number_of_subscribers();
        if expected == 0 {
            return Ok(());
        }
        let listener = event
            .listener_builder()
            .create()
            .map_err(err(format!("cannot create listener on {}", self.service)))?;
        let _ = self.publisher.update_connections();
        let start = std::time::Instant::now();
        let mut acks = 0usize;
        while acks < expected && start.elapsed() < HANDSHAKE_TIMEOUT {
            self.notifier
                .notify_with_custom_event_id(EventId::new(EVENT_PUBLISHER_HELLO))
                .map_err(err(format!("cannot notify on {}", self.service)))?;
            listener
                .timed_wait(
                    |e| {
                        if e.id.as_value() == EVENT_SUBSCRIBER_ACK {
                            acks += e.count as usize;
                        }
                    },
                    std::time::Duration::from_millis(100),
                )
                .map_err(err(format!("waiting for subscribers on {}", self.service)))?;
        }
        if acks < expected {
            tracing::warn!(
                "{}: {acks} of {expected} subscribers acknowledged within {HANDSHAKE_TIMEOUT:?}",
                self.service
            );
        }
        Ok(())
    }

    /// Loan `count` elements, let `fill` write the header and the elements in place, send.
    /// The kit sets the header's `seq` and `count`, and `stamp_ns` before `fill` runs (which may
    /// refine it); `fill` writes everything else, flags included.
    pub fn publish_with(
        &mut self,
        stamp_ns: u64,
        count: usize,
        fill: impl FnOnce(&mut T::Header, &mut [T::Element]) -> Result<()>,
    ) -> Result<()> {
        self.publish_if(stamp_ns, count, |h, e| fill(h, e).map(|()| true))
            .map(drop)
    }

    /// Like [`TopicPublisher::publish_with`], for a producer that learns only while writing
    /// whether it has a message (a source waiting for its next frame): `fill` returns `false`
    /// to give the loan back unsent. Returns whether a message went out.
    pub fn publish_if(
        &mut self,
        stamp_ns: u64,
        count: usize,
        fill: impl FnOnce(&mut T::Header, &mut [T::Element]) -> Result<bool>,
    ) -> Result<bool> {
        let mut sample = self.publisher.loan_slice(count).map_err(err(format!(
            "cannot loan {count} elements on {}",
            self.service
        )))?;
        let mut header = T::Header::default();
        header.stream_mut().stamp_ns = stamp_ns;
        if !fill(&mut header, sample.payload_mut())? {
            return Ok(false);
        }
        let stream = header.stream_mut();
        stream.seq = self.seq;
        stream.count = count as u32;
        let now = now_ns();
        if stream.capture_ns == 0 {
            // The frame's capture time if this process took the frame in; else it begins here.
            stream.capture_ns = latency::capture_time_of(stream.stamp_ns).unwrap_or(now);
        }
        if !stream.is_end_of_stream() && carries_frames(T::NAME) {
            self.ages.push(now, now.saturating_sub(stream.capture_ns));
        }
        *sample.user_header_mut() = header;
        self.send(sample).map(|()| true)
    }

    /// Publish a header and a copy of `elements` (for small messages).
    pub fn publish_copy(&mut self, header: T::Header, elements: &[T::Element]) -> Result<()> {
        let stamp = header.stream().stamp_ns;
        self.publish_with(stamp, elements.len(), |h, out| {
            *h = header;
            out.copy_from_slice(elements);
            Ok(())
        })
    }

    /// The last message of a finite stream: no elements, `FLAG_END_OF_STREAM`. Returns once
    /// every subscriber has taken it (bounded), because samples still queued when this
    /// process exits would be lost to a subscriber that drains late.
    pub fn end_of_stream(&mut self, stamp_ns: u64) -> Result<()> {
        let expected = self._service.dynamic_config().number_of_subscribers();
        let listener = self
            .event
            .listener_builder()
            .create()
            .map_err(err(format!("cannot create listener on {}", self.service)))?;
        self.publish_with(stamp_ns, 0, |h, _| {
            h.stream_mut().flags |= FLAG_END_OF_STREAM;
            Ok(())
        })?;
        let timeout = match self.pacing {
            Pacing::Lossless { .. } => END_ACK_TIMEOUT,
            Pacing::Live => std::time::Duration::from_millis(500),
        };
        let mine = end_ack_id(self.publisher.id().value());
        let start = std::time::Instant::now();
        let mut acks = 0usize;
        // A subscriber that exits (its port goes) or dies (the launcher removes its node) is
        // not waited for; one that joins now finds the end in its own time.
        let waiting_for = || expected.min(self.subscribers());
        while acks < waiting_for() && start.elapsed() < timeout {
            listener
                .timed_wait(
                    |e| {
                        if e.id.as_value() == mine {
                            acks += e.count as usize;
                        }
                    },
                    std::time::Duration::from_millis(100),
                )
                .map_err(err(format!(
                    "waiting for end-of-stream acks on {}",
                    self.service
                )))?;
        }
        if acks < waiting_for() {
            tracing::warn!(
                "{}: {acks} of {expected} subscribers took the end of stream within {timeout:?}",
                self.service
            );
        }
        Ok(())
    }

    /// Lossless delivery: a subscriber that went away mid-stream (crashed, or killed as hung)
    /// is waited for, up to the deadline, so that what is sent while it restarts stays within
    /// the history its restart takes back, rather than run on past it. Not for the end of
    /// stream: a subscriber that has all it needs may leave before it.
    fn wait_for_departed_subscribers(&mut self, end_of_stream: bool) {
        let Pacing::Lossless { deadline } = self.pacing else {
            return;
        };
        let now = self.subscribers();
        if end_of_stream || now >= self.most_subscribers {
            self.most_subscribers = self.most_subscribers.max(now);
            return;
        }
        let start = std::time::Instant::now();
        while self.subscribers() < self.most_subscribers && start.elapsed() < deadline {
            crate::health::mark_progress();
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        let back = self.subscribers();
        if back < self.most_subscribers {
            tracing::warn!(
                "{}: {} of {} subscribers gone for {deadline:?}: going on without them",
                self.service,
                self.most_subscribers - back,
                self.most_subscribers
            );
        } else {
            tracing::info!(
                "{}: a subscriber came back after {:?}",
                self.service,
                start.elapsed()
            );
        }
        self.most_subscribers = back;
    }

    fn send(
        &mut self,
        sample: iceoryx2::sample_mut::SampleMut<ipc::Service, [T::Element], T::Header>,
    ) -> Result<()> {
        self.wait_for_departed_subscribers(sample.user_header().stream().is_end_of_stream());
        let subscribers = self._service.dynamic_config().number_of_subscribers();
        let recipients = sample
            .send()
            .map_err(err(format!("cannot send on {}", self.service)))?;
        // A subscriber whose buffer stayed full past the deadline, or that has not opened its
        // side of the connection, did not get this message.
        self.dropped.fetch_add(
            subscribers.saturating_sub(recipients) as u64,
            Ordering::Relaxed,
        );
        let recovered = self
            .stalls
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .settle();
        if recovered > 0 {
            tracing::info!(
                "{}: {recovered} stalled subscriber(s) caught up, delivering to them again",
                self.service
            );
        }
        self.seq += 1;
        self.notifier
            .notify_with_custom_event_id(EventId::new(EVENT_SAMPLE))
            .map_err(err(format!("cannot notify on {}", self.service)))?;
        Ok(())
    }

    /// Deliver history to subscribers that joined since the last send (latched topics).
    pub fn update_connections(&self) {
        if let Err(e) = self.publisher.update_connections() {
            tracing::debug!("{}: update_connections: {e:?}", self.service);
        }
    }

    pub fn sent(&self) -> u64 {
        self.seq
    }
    /// Age (since capture) of the messages sent over the last second at the quantiles `q`.
    pub fn age_quantiles<const N: usize>(&self, q: [f64; N]) -> Option<[u64; N]> {
        self.ages.quantiles(now_ns(), q)
    }
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
    pub fn service_name(&self) -> &str {
        &self.service
    }
    pub fn subscribers(&self) -> usize {
        self._service.dynamic_config().number_of_subscribers()
    }
}

/// Subscribes to topic `T`; attach [`TopicSubscriber::listener`] to a WaitSet and call
/// [`TopicSubscriber::drain`] when it fires. Counts the messages it missed (sequence gaps).
pub struct TopicSubscriber<T: Topic> {
    _service: Service<T>,
    subscriber: Subscriber<ipc::Service, [T::Element], T::Header>,
    /// Stamp of the newest message taken (time-ordered topics).
    newest: Cell<Option<u64>>,
    /// Messages skipped as not newer than the newest taken.
    stale: Cell<u64>,
    listener: Listener<ipc::Service>,
    notifier: Notifier<ipc::Service>,
    // Cells: `drain` takes `&self` so the listener can stay attached to a WaitSet meanwhile.
    /// Per publisher (origin): the next expected sequence number, and whether it has ended.
    next_seq: RefCell<HashMap<u128, (u64, bool)>>,
    received: Cell<u64>,
    missed: Cell<u64>,
    finished: Cell<bool>,
    service: String,
}

impl<T: Topic> TopicSubscriber<T> {
    /// A pipeline consumer: it takes the history when it joins, so a restarted process catches
    /// up on what it missed while it was down; what it had already (its stamps are not newer)
    /// is skipped.
    pub fn new(node: &Node<ipc::Service>, sensor: &str, pacing: Pacing) -> Result<Self> {
        let service = open_service::<T>(node, sensor, pacing)?;
        Self::with_service(node, sensor, service, true)
    }

    /// A consumer that takes only what is published from now on (the recorder: a restarted
    /// recorder must not write the history into its new file again).
    pub fn from_now_on(node: &Node<ipc::Service>, sensor: &str, pacing: Pacing) -> Result<Self> {
        let service = open_service::<T>(node, sensor, pacing)?;
        Self::with_service(node, sensor, service, false)
    }

    fn create_port(
        service: &Service<T>,
        name: &str,
        take_history: bool,
    ) -> Result<Subscriber<ipc::Service, [T::Element], T::Header>> {
        let depth = depth_of(T::NAME);
        // iceoryx2's default is the whole history.
        let history = match T::DELIVERY {
            Delivery::Latched => 1,
            Delivery::Stream if take_history => depth.history,
            Delivery::Stream => 0,
        };
        let builder = service
            .subscriber_builder()
            .buffer_size(depth.buffer)
            .history_request(history);
        let subscriber = builder
            .create()
            .map_err(err(format!("cannot create subscriber on {name}")))?;
        // Open the receiving side towards publishers that already exist (a restarted process
        // joining a running pipeline).
        let _ = subscriber.has_samples();
        Ok(subscriber)
    }

    /// Join a topic that already exists, whatever its pacing (the topic tools).
    pub fn open_existing(node: &Node<ipc::Service>, sensor: &str) -> Result<Self> {
        let name = service_name(sensor, T::NAME);
        let service_name = ServiceName::new(&name).map_err(err(format!("service name {name}")))?;
        let service = node
            .service_builder(&service_name)
            .publish_subscribe::<[T::Element]>()
            .user_header::<T::Header>()
            .open()
            .map_err(err(format!("cannot open topic {name}")))?;
        Self::with_service(node, sensor, service, false)
    }

    fn with_service(
        node: &Node<ipc::Service>,
        sensor: &str,
        service: Service<T>,
        take_history: bool,
    ) -> Result<Self> {
        let name = service_name(sensor, T::NAME);
        let subscriber = Self::create_port(&service, &name, take_history)?;
        let event = open_event(node, sensor, T::NAME)?;
        let listener = event
            .listener_builder()
            .create()
            .map_err(err(format!("cannot create listener on {name}")))?;
        let notifier = event
            .notifier_builder()
            .create()
            .map_err(err(format!("cannot create notifier on {name}")))?;
        Ok(Self {
            _service: service,
            subscriber,
            newest: Cell::new(None),
            stale: Cell::new(0),
            listener,
            notifier,
            next_seq: RefCell::new(HashMap::new()),
            received: Cell::new(0),
            missed: Cell::new(0),
            finished: Cell::new(false),
            service: name,
        })
    }

    /// Whether samples wait to be drained (without taking them).
    pub fn has_samples(&self) -> Result<bool> {
        self.subscriber
            .has_samples()
            .map_err(err(format!("cannot look into {}", self.service)))
    }

    /// The event listener to attach to a WaitSet.
    pub fn listener(&self) -> &Listener<ipc::Service> {
        &self.listener
    }

    /// Consume pending wake-ups and every sample waiting, in order. `on_message` sees each
    /// header and its elements in shared memory (zero copy). An end-of-stream message marks the
    /// subscriber finished and is passed on too. Returns the number of messages handled.
    pub fn drain(
        &self,
        mut on_message: impl FnMut(&T::Header, &[T::Element]) -> Result<()>,
    ) -> Result<usize> {
        // Wake-ups carry no data, samples are the truth; but a publisher's hello asks us to
        // connect to it and acknowledge.
        let mut hello = false;
        let _ = self
            .listener
            .try_wait(|e| hello |= e.id.as_value() == EVENT_PUBLISHER_HELLO);
        if hello {
            let _ = self.subscriber.has_samples();
            self.notifier
                .notify_with_custom_event_id(EventId::new(EVENT_SUBSCRIBER_ACK))
                .map_err(err(format!("cannot acknowledge on {}", self.service)))?;
        }
        let mut handled = 0;
        loop {
            let sample = self
                .subscriber
                .receive()
                .map_err(err(format!("cannot receive on {}", self.service)))?;
            let Some(sample) = sample else { break };
            let header = *sample.user_header();
            let origin = sample.origin().value();
            let stream = header.stream();
            if !stream.is_end_of_stream()
                && time_ordered(T::NAME)
                && self.newest.get().is_some_and(|n| stream.stamp_ns <= n)
            {
                // A repeat: a restarted producer catching up from its input's history.
                self.stale.set(self.stale.get() + 1);
                self.account_repeat(origin, stream);
                continue;
            }
            self.account(origin, stream);
            if !stream.is_end_of_stream() {
                self.newest.set(Some(stream.stamp_ns));
                if carries_frames(T::NAME) {
                    latency::note_input(stream.stamp_ns, stream.capture_ns);
                }
            }
            let count = (stream.count as usize).min(sample.payload().len());
            on_message(&header, &sample.payload()[..count])?;
            if header.stream().is_end_of_stream() {
                drop(sample);
                self.notifier
                    .notify_with_custom_event_id(EventId::new(end_ack_id(origin)))
                    .map_err(err(format!(
                        "cannot acknowledge the end on {}",
                        self.service
                    )))?;
            }
            handled += 1;
        }
        Ok(handled)
    }

    fn account(&self, origin: u128, stream: &StreamHeader) {
        self.received.set(self.received.get() + 1);
        let mut next_seq = self.next_seq.borrow_mut();
        let (expected, ended) = next_seq.entry(origin).or_insert((stream.seq, false));
        if stream.seq > *expected {
            self.missed.set(self.missed.get() + stream.seq - *expected);
        }
        *expected = (*expected).max(stream.seq + 1);
        *ended |= stream.is_end_of_stream();
        // A topic with several publishers (e.g. the trajectory in `odom` and in `map`) ends
        // when every publisher seen so far has ended.
        self.finished
            .set(next_seq.values().all(|&(_, ended)| ended));
    }

    /// A repeat still tells which messages of its publisher have been seen.
    fn account_repeat(&self, origin: u128, stream: &StreamHeader) {
        let mut next_seq = self.next_seq.borrow_mut();
        let (expected, _) = next_seq.entry(origin).or_insert((stream.seq + 1, false));
        *expected = (*expected).max(stream.seq + 1);
    }

    /// True once a publisher has sent its end-of-stream message and every other publisher
    /// seen has too, or has gone (crashed: its restart publishes under a new id).
    pub fn finished(&self) -> bool {
        if self.finished.get() {
            return true;
        }
        let next_seq = self.next_seq.borrow();
        if !next_seq.values().any(|&(_, ended)| ended) {
            return false;
        }
        let mut live = HashSet::new();
        self._service.dynamic_config().list_publishers(|p| {
            live.insert(p.publisher_id.value());
            CallbackProgression::Continue
        });
        let finished = next_seq
            .iter()
            .all(|(origin, &(_, ended))| ended || !live.contains(origin));
        self.finished.set(finished);
        finished
    }
    pub fn received(&self) -> u64 {
        self.received.get()
    }
    /// Publishers on the topic now (a topic no process of the pipeline publishes has none).
    pub fn publishers(&self) -> usize {
        self._service.dynamic_config().number_of_publishers()
    }
    /// Messages lost to overflow or drop, from sequence gaps.
    pub fn missed(&self) -> u64 {
        self.missed.get()
    }
    /// Take only messages newer than `stamp_ns` (a restarted process that rebuilt its state
    /// up to there from its own journal).
    pub fn skip_until(&self, stamp_ns: u64) {
        self.newest
            .set(Some(stamp_ns.max(self.newest.get().unwrap_or(0))));
    }
    /// Repeats skipped (not newer than the newest message taken).
    pub fn stale(&self) -> u64 {
        self.stale.get()
    }
    pub fn service_name(&self) -> &str {
        &self.service
    }
}
