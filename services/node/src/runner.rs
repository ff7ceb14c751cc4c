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
}

impl<T: Topic> Input for TopicSubscriber<T> {
    fn listener(&self) -> &Listener<ipc::Service> {
        TopicSubscriber::listener(self)
    }
    fn finished(&self) -> bool {
        TopicSubscriber::finished(self)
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

    fn ended(&self) -> bool {
        !self.awaited.is_empty() && self.awaited.iter().all(|i| i.finished())
    }
}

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
    loop {
        let running = wakeup.wait(TICK)?;
        service.on_wake()?;
        let ending = if inputs.ended() {
            Some(Ending::EndOfStream)
        } else if !running {
            Some(Ending::Stopped)
        } else {
            None
        };
        let mut sources: Vec<&dyn Counters> = inputs.all().map(|i| i as &dyn Counters).collect();
        match ending {
            None => {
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
