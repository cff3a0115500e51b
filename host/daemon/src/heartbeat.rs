//! The planner-link heartbeat: which link started (or last resumed) the running job, and
//! when each link was last heard. A job whose link stays silent longer than
//! `planner_silence_timeout_s` pauses (see [`crate::job`]); a closed link is silent for good.

use std::collections::HashMap;
use std::future::Future;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::Duration;

use tokio::time::Instant;

tokio::task_local! {
    /// The planner link whose request is being answered.
    static LINK: u64;
}

/// Last-heard times of the planner links and the running job's owner.
#[derive(Default)]
pub(crate) struct Heartbeat {
    next: AtomicU64,
    heard: Mutex<HashMap<u64, Instant>>,
    owner: Mutex<Option<u64>>,
}

impl Heartbeat {
    /// A new link, heard now; its id.
    pub fn open(&self) -> u64 {
        let id = self.next.fetch_add(1, Ordering::Relaxed);
        self.heard(id);
        id
    }

    /// Link `id` sent a frame.
    pub fn heard(&self, id: u64) {
        if let Ok(mut h) = self.heard.lock() {
            h.insert(id, Instant::now());
        }
    }

    /// Link `id` closed: silent from now on.
    pub fn close(&self, id: u64) {
        if let Ok(mut h) = self.heard.lock() {
            h.remove(&id);
        }
    }

    /// Answers `f` as a request of link `id` (so [`Heartbeat::adopt`] knows who asked).
    pub async fn scope<F: Future>(id: u64, f: F) -> F::Output {
        LINK.scope(id, f).await
    }

    /// Makes the link of the request being answered the running job's owner (none for a
    /// request made in-process, which no heartbeat can watch).
    pub fn adopt(&self) {
        let link = LINK.try_with(|l| *l).ok();
        if let Ok(mut o) = self.owner.lock() {
            *o = link;
        }
    }

    /// Whether the owner of the running job has been silent for longer than `timeout`
    /// (never with no owner or a zero timeout).
    pub fn owner_silent(&self, timeout: Duration) -> bool {
        if timeout.is_zero() {
            return false;
        }
        let Some(id) = self.owner.lock().ok().and_then(|o| *o) else {
            return false;
        };
        match self.heard.lock().ok().and_then(|h| h.get(&id).copied()) {
            Some(t) => Instant::now() - t > timeout,
            None => true,
        }
    }
}
