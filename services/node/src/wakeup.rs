//! The one way an egoradar process sleeps: an iceoryx2 WaitSet over its subscribers' event
//! listeners, woken by a publisher's notify, a timeout (for periodic work such as health
//! reports) or a termination signal.

use anyhow::{anyhow, Result};
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use std::time::Duration;

pub struct Wakeup {
    waitset: WaitSet<ipc::Service>,
}

impl Wakeup {
    pub fn new() -> Result<Self> {
        let waitset = WaitSetBuilder::new()
            .create::<ipc::Service>()
            .map_err(|e| anyhow!("cannot create waitset: {e:?}"))?;
        Ok(Self { waitset })
    }

    /// Attach listeners; they stay attached while the returned guards live.
    pub fn attach<'w, 'a>(
        &'w self,
        listeners: &[&'a Listener<ipc::Service>],
    ) -> Result<Vec<WaitSetGuard<'w, 'a, ipc::Service>>> {
        listeners
            .iter()
            .map(|l| {
                self.waitset
                    .attach_notification(*l)
                    .map_err(|e| anyhow!("cannot attach to waitset: {e:?}"))
            })
            .collect()
    }

    /// Sleep until a listener fires or `timeout` passes. `false` once SIGINT/SIGTERM arrived:
    /// the caller should finish up. Any other signal that cuts the wait short (SIGCONT after a
    /// SIGSTOP, a debugger's) is only a wake-up.
    pub fn wait(&self, timeout: Duration) -> Result<bool> {
        let run = self
            .waitset
            .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, timeout)
            .map_err(|e| anyhow!("waitset: {e:?}"))?;
        Ok(!matches!(run, WaitSetRunResult::TerminationRequest))
    }
}
