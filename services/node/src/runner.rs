//! The one loop every stream service runs: mark ready, sleep in the WaitSet until an input
//! fires (or a tick passes), let the service take what arrived, report health, and end when its
//! inputs have ended or a stop was asked for. A service is only its wiring: the inputs it
//! waits on and what it does with them ([`Service`]).

use crate::{Counters, HealthReporter, ProcessContext, TopicSubscriber, Wakeup};
use anyhow::Result;
use egoradar_types::topics::Topic;
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;
use std::time::Duration;

/// The longest a service sleeps without news: its heartbeat period on `health`.
pub const TICK: Duration = Duration::from_secs(1);

/// Why a service's loop ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ending {
    /// Every awaited input sent its end of stream.
    EndOfStream,
    /// SIGINT/SIGTERM.
    Stopped,
}

/// What a service does in the loop.
pub trait Service: Counters {
    /// Take what the inputs hold now and publish what follows from it.
    fn on_wake(&mut self) -> Result<()>;
    /// The loop is over: end the outputs, flush files, write results.
    fn finish(&mut self, why: Ending) -> Result<()>;
}

/// Something a service listens to: it wakes the loop and reports its counters.
pub trait Input: Counters {
    fn listener(&self) -> &Listener<ipc::Service>;
    fn finished(&self) -> bool;
    /// The topic's service name, for the log.
    fn name(&self) -> &str;
    /// Nothing received and no publisher now: a topic nobody in this run publishes, or one
    /// whose publishers ended before this subscriber joined (a restarted recorder).
    fn unpublished(&self) -> bool {
        false
    }
}

impl<T: Topic> Input for TopicSubscriber<T> {
    fn listener(&self) -> &Listener<ipc::Service> {
        TopicSubscriber::listener(self)
    }
    fn finished(&self) -> bool {
        TopicSubscriber::finished(self)
    }
    fn name(&self) -> &str {
        self.service_name()
    }
    fn unpublished(&self) -> bool {
        self.received() == 0 && self.publishers() == 0
    }
}

/// The inputs of a service: the streams whose ends end it, and inputs that only wake it
/// (configuration, optional streams).
#[derive(Default)]
pub struct Inputs<'a> {
    awaited: Vec<&'a dyn Input>,
    others: Vec<&'a dyn Input>,
}

impl<'a> Inputs<'a> {
    pub fn new() -> Self {
        Self::default()
    }
    /// A stream the service runs until it ends.
    pub fn stream(mut self, input: &'a dyn Input) -> Self {
        self.awaited.push(input);
        self
    }
    /// An input that wakes the service but whose end is not awaited.
    pub fn optional(mut self, input: &'a dyn Input) -> Self {
        self.others.push(input);
        self
    }

    fn all(&self) -> impl Iterator<Item = &'a dyn Input> + '_ {
        self.awaited.iter().chain(&self.others).copied()
    }

    /// The awaited streams still open, once at least one has ended (or, `draining`, from the
    /// start); `Some(empty)` when every one has. Computed once per wake: it is the loop's test.
    fn still_open(&self, draining: bool) -> Option<Vec<&'a str>> {
        if self.awaited.is_empty() {
            return None;
        }
        still_open(
            self.awaited.iter().map(|i| (i.name(), i.finished())),
            draining,
            |k| self.awaited[k].unpublished(),
        )
    }
}

/// Of the awaited streams `(name, finished)`, those still open, or `None` while none has
/// ended. Once one has, or in a process started while the pipeline was `draining`, an
/// `unpublished` stream (asked only then: it reads the publishers) is not waited for: its end
/// was either never coming or sent before this process subscribed.
fn still_open<'a>(
    awaited: impl Iterator<Item = (&'a str, bool)> + Clone,
    draining: bool,
    unpublished: impl Fn(usize) -> bool,
) -> Option<Vec<&'a str>> {
    if !draining && !awaited.clone().any(|(_, finished)| finished) {
        return None;
    }
    let open = awaited
        .enumerate()
        .filter(|&(k, (_, finished))| !finished && !unpublished(k))
        .map(|(_, (name, _))| name)
        .collect();
    Some(open)
}

/// How long a partly ended set of inputs may wait before the log names what it waits for.
const WAIT_REPORT: Duration = Duration::from_secs(5);

/// Run `service` on `inputs` until they end or a stop is asked for.
pub fn run_service(
    ctx: &ProcessContext,
    node: &Node<ipc::Service>,
    inputs: Inputs<'_>,
    service: &mut dyn Service,
) -> Result<Ending> {
    let mut health = HealthReporter::new(node, ctx)?;
    let wakeup = Wakeup::new()?;
    let listeners: Vec<_> = inputs.all().map(|i| i.listener()).collect();
    let _guards = wakeup.attach(&listeners)?;
    ctx.mark_ready()?;
    // Since when some awaited streams have ended and others not.
    let mut partly_ended: Option<(std::time::Instant, bool)> = None;
    loop {
        let running = wakeup.wait(TICK)?;
        service.on_wake()?;
        let open = inputs.still_open(ctx.started_draining);
        let ending = if open.as_ref().is_some_and(Vec::is_empty) {
            Some(Ending::EndOfStream)
        } else if !running {
            Some(Ending::Stopped)
        } else {
            None
        };
        let mut sources: Vec<&dyn Counters> = inputs.all().map(|i| i as &dyn Counters).collect();
        match ending {
            None => {
                report_still_open(open.unwrap_or_default(), &mut partly_ended);
                sources.push(&*service);
                health.tick(&sources, &[])?;
            }
            Some(why) => {
                drop(sources);
                service.finish(why)?;
                let mut sources: Vec<&dyn Counters> =
                    inputs.all().map(|i| i as &dyn Counters).collect();
                sources.push(&*service);
                health.report(&sources, &[])?;
                tracing::info!("{why:?}");
                return Ok(why);
            }
        }
    }
}

/// A stream that never ends keeps the service, and so the run, alive: say which one.
fn report_still_open(open: Vec<&str>, partly_ended: &mut Option<(std::time::Instant, bool)>) {
    if open.is_empty() {
        *partly_ended = None;
        return;
    }
    let (since, reported) = partly_ended.get_or_insert((std::time::Instant::now(), false));
    if !*reported && since.elapsed() >= WAIT_REPORT {
        *reported = true;
        tracing::warn!(
            "still waiting {:?} for the end of {}",
            since.elapsed(),
            open.join(", ")
        );
    }
}

#[cfg(test)]
mod tests {
    /// `still_open` over `(name, finished, unpublished)` triples.
    fn open_of(
        awaited: &[(&'static str, bool, bool)],
        draining: bool,
    ) -> Option<Vec<&'static str>> {
        super::still_open(
            awaited.iter().map(|&(name, finished, _)| (name, finished)),
            draining,
            |k| awaited[k].2,
        )
    }

    #[test]
    fn nothing_ends_before_a_stream_has_ended() {
        let awaited = [("cube", false, true), ("odometry", false, false)];
        assert_eq!(open_of(&awaited, false), None);
        // The publishers are not read until then.
        let unasked = super::still_open(
            awaited.iter().map(|&(name, finished, _)| (name, finished)),
            false,
            |_| panic!("unpublished asked before any stream ended"),
        );
        assert_eq!(unasked, None);
    }

    #[test]
    fn once_one_stream_ended_the_unpublished_ones_are_not_waited_for() {
        // A restarted recorder: the capture sent its end before the recorder subscribed.
        let awaited = [
            ("cube", false, true),
            ("odometry", true, false),
            ("trajectory", false, false),
        ];
        assert_eq!(open_of(&awaited, false), Some(vec!["trajectory"]));
        let awaited = [("cube", false, true), ("odometry", true, false)];
        assert_eq!(open_of(&awaited, false), Some(vec![]));
    }

    #[test]
    fn a_process_restarted_while_draining_does_not_wait_for_an_unpublished_stream() {
        // A DSP killed after the capture's end: its restart finds no capture any more.
        let awaited = [("cube", false, true)];
        assert_eq!(open_of(&awaited, true), Some(vec![]));
        let awaited = [("cube", false, false)];
        assert_eq!(open_of(&awaited, true), Some(vec!["cube"]));
    }

    #[test]
    fn a_stream_that_ended_counts_as_ended_whatever_its_publishers() {
        let awaited = [("cube", true, true), ("odometry", true, false)];
        assert_eq!(open_of(&awaited, false), Some(vec![]));
    }
}
