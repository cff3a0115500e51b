//! The daemon's shared state: the head state machine, latched faults, the job table, the
//! active job's control channel, the event broadcast and the background tasks. Request
//! handling ([`crate::core`]), the job executor ([`crate::job`]) and the device monitor
//! ([`crate::monitor`]) all work on one [`Inner`]; this module depends on none of them.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use apache_protocol::planner::{
    self as pl, Event, HeadFault, HeadState, JobState, JobSummary, JOBS_PER_PAGE,
};
use tokio::sync::{broadcast, watch};
use tokio::task::{AbortHandle, JoinHandle};

use crate::config::DaemonConfig;
use crate::devices::Devices;
use crate::journal::{Journal, Replay};
use crate::motion::Motion;

/// What the planner asked of the running job.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Control {
    /// Keep going.
    Run,
    /// Stop motion and wait for `Resume`.
    Pause,
    /// Stop and end the job as aborted.
    Abort,
}

/// The job being executed (running or paused).
pub(crate) struct ActiveJob {
    pub id: u32,
    pub control: watch::Sender<Control>,
    pub task: AbortHandle,
}

impl ActiveJob {
    /// Sets the job's control to `to` if it is `from` now; whether it changed.
    pub fn switch(&self, from: Control, to: Control) -> bool {
        self.control.send_if_modified(|c| {
            let ch = *c == from;
            if ch {
                *c = to;
            }
            ch
        })
    }
}

/// What `ListJobs` reports about a job.
#[derive(Debug, Clone, Copy)]
pub(crate) struct JobInfo {
    pub state: JobState,
    pub readings: u32,
    pub leaks: u16,
}

/// Every job the daemon knows, with the order they were started in.
#[derive(Default)]
pub(crate) struct JobTable {
    info: BTreeMap<u32, JobInfo>,
    /// Job ids, oldest first.
    order: Vec<u32>,
}

impl JobTable {
    /// The jobs found in the data dir's `jobs/`; interrupted ones are `Resumable`.
    pub fn load(dir: &Path) -> Self {
        let mut table = Self::default();
        let Ok(rd) = std::fs::read_dir(dir) else {
            return table;
        };
        let mut order = Vec::new();
        for e in rd.flatten() {
            let Some(id) = e.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else {
                continue;
            };
            let path = Journal::path_for(&e.path());
            let Ok(replay) = Replay::load(&path) else {
                continue;
            };
            if replay.spec.is_none() {
                tracing::warn!(job = id, "journal without a start record ignored");
                continue;
            }
            let state = match replay.end.as_deref() {
                Some("done") => JobState::Done,
                Some("aborted") => JobState::Aborted,
                Some("failed") => JobState::Failed,
                Some("incomplete") => JobState::Incomplete,
                _ => JobState::Resumable,
            };
            let leaks = std::fs::read(e.path().join("report.json"))
                .ok()
                .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
                .and_then(|v| {
                    v.get("leaks")
                        .and_then(|l| l.as_array())
                        .map(|a| a.len() as u16)
                })
                .unwrap_or(0);
            let mtime = std::fs::metadata(&path).and_then(|m| m.modified()).ok();
            order.push((mtime, id));
            table.info.insert(
                id,
                JobInfo {
                    state,
                    readings: replay.readings.len() as u32,
                    leaks,
                },
            );
        }
        order.sort();
        table.order = order.into_iter().map(|(_, id)| id).collect();
        table
    }

    /// Whether job `id` is known.
    pub fn contains(&self, id: u32) -> bool {
        self.info.contains_key(&id)
    }

    /// Job `id`'s entry.
    pub fn get(&self, id: u32) -> Option<&JobInfo> {
        self.info.get(&id)
    }

    /// Job `id`'s entry, to update.
    pub fn get_mut(&mut self, id: u32) -> Option<&mut JobInfo> {
        self.info.get_mut(&id)
    }

    /// Sets job `id`'s entry; a new id becomes the newest job.
    pub fn insert(&mut self, id: u32, info: JobInfo) {
        if !self.info.contains_key(&id) {
            self.order.push(id);
        }
        self.info.insert(id, info);
    }

    /// One `ListJobs` page: up to [`JOBS_PER_PAGE`] jobs from the `start`-th newest, and
    /// whether more follow.
    pub fn page(&self, start: u32) -> (heapless::Vec<JobSummary, JOBS_PER_PAGE>, bool) {
        let mut jobs = heapless::Vec::new();
        let newest: Vec<u32> = self.order.iter().rev().copied().collect();
        let start = start as usize;
        for id in newest.iter().skip(start).take(JOBS_PER_PAGE) {
            if let Some(j) = self.info.get(id) {
                let _ = jobs.push(JobSummary {
                    job_id: *id,
                    state: j.state,
                    readings: j.readings,
                    leaks: j.leaks,
                });
            }
        }
        (jobs, newest.len() > start.saturating_add(JOBS_PER_PAGE))
    }
}

/// The mutable part of the daemon, behind one lock.
pub(crate) struct CoreState {
    pub state: HeadState,
    pub faults: u32,
    pub active: Option<ActiveJob>,
    pub jobs: JobTable,
    /// The motion task of a `Home` or `GoTo` request.
    pub manual: Option<JoinHandle<()>>,
}

/// The daemon: configuration, devices, motion gate, state and events.
pub(crate) struct Inner {
    pub cfg: DaemonConfig,
    pub devices: Devices,
    pub motion: Motion,
    pub events: broadcast::Sender<Event>,
    pub st: Mutex<CoreState>,
    pub tasks: Mutex<Vec<AbortHandle>>,
    /// Authentication and damage counters of the planner links.
    pub link: std::sync::Arc<crate::link::LinkGuard>,
    /// Planner links last heard, and the running job's owner.
    pub heartbeat: crate::heartbeat::Heartbeat,
    /// The Foxglove context every job's recording channels live on (and the live server).
    pub foxglove: std::sync::Arc<foxglove::Context>,
    /// The live Foxglove server, when `recording.foxglove` is set.
    pub live: Mutex<Option<foxglove::WebSocketServerHandle>>,
}

impl Drop for Inner {
    fn drop(&mut self) {
        self.abort_all();
    }
}

impl Inner {
    /// An `Idle` daemon knowing `jobs` (starts no task).
    pub fn new(
        cfg: DaemonConfig,
        devices: Devices,
        motion: Motion,
        jobs: JobTable,
        link: std::sync::Arc<crate::link::LinkGuard>,
    ) -> Self {
        let (events, _) = broadcast::channel(1 << 16);
        Self {
            cfg,
            devices,
            motion,
            events,
            st: Mutex::new(CoreState {
                state: HeadState::Idle,
                faults: 0,
                active: None,
                jobs,
                manual: None,
            }),
            tasks: Mutex::new(Vec::new()),
            link,
            heartbeat: Default::default(),
            foxglove: foxglove::Context::new(),
            live: Mutex::new(None),
        }
    }

    /// Keeps `h` to abort it when the daemon stops.
    pub fn track(&self, h: AbortHandle) {
        if let Ok(mut t) = self.tasks.lock() {
            t.retain(|h| !h.is_finished());
            t.push(h);
        }
    }

    /// Aborts every task, the active job and any manual motion.
    pub fn abort_all(&self) {
        if let Ok(mut t) = self.tasks.lock() {
            for h in t.drain(..) {
                h.abort();
            }
        }
        if let Ok(mut st) = self.st.lock() {
            if let Some(a) = st.active.take() {
                a.task.abort();
            }
            if let Some(m) = st.manual.take() {
                m.abort();
            }
        }
    }

    /// Where job `id` keeps its journal and products.
    pub fn job_dir(&self, id: u32) -> PathBuf {
        self.cfg.data_dir.join("jobs").join(id.to_string())
    }

    /// The head's state (`Fault` if the state lock is poisoned).
    pub fn state(&self) -> HeadState {
        self.st.lock().map(|s| s.state).unwrap_or(HeadState::Fault)
    }

    /// Moves the state machine to `to` (logged and sent as `StateChanged`).
    pub fn set_state(&self, to: HeadState) {
        let from = {
            let Ok(mut st) = self.st.lock() else { return };
            let from = st.state;
            if from == to {
                return;
            }
            st.state = to;
            from
        };
        tracing::info!(?from, ?to, "state");
        let _ = self.events.send(Event::StateChanged { from, to });
    }

    /// Sets the state only if it is `from` now.
    pub fn transition(&self, from: HeadState, to: HeadState) -> bool {
        if self.state() == from {
            self.set_state(to);
            true
        } else {
            false
        }
    }

    /// Sends an event to every planner.
    pub fn event(&self, e: Event) {
        let _ = self.events.send(e);
    }

    /// Latches (`on`) or clears a fault; a newly latched one is logged and sent as `Fault`.
    pub fn fault(&self, code: HeadFault, on: bool, detail: &str) {
        let changed = {
            let Ok(mut st) = self.st.lock() else { return };
            let before = st.faults;
            if on {
                st.faults |= code.bit();
            } else {
                st.faults &= !code.bit();
            }
            before != st.faults
        };
        if changed && on {
            tracing::warn!(?code, detail, "fault");
            self.event(Event::Fault {
                code,
                detail: pl::truncated(detail),
            });
        } else if changed {
            tracing::info!(?code, "fault cleared");
        }
    }

    /// Pauses the running job, if any (a paused or aborting one is left alone).
    pub fn pause_job(&self) {
        if let Ok(st) = self.st.lock() {
            if let Some(a) = &st.active {
                a.switch(Control::Run, Control::Pause);
            }
        }
    }

    /// Updates job `id`'s table entry.
    pub fn update_job(&self, id: u32, f: impl FnOnce(&mut JobInfo)) {
        if let Ok(mut st) = self.st.lock() {
            if let Some(j) = st.jobs.get_mut(id) {
                f(j);
            }
        }
    }

    /// Ends the active job's bookkeeping (called by the job task as it finishes).
    pub fn job_finished(&self, id: u32, state: JobState) {
        if let Ok(mut st) = self.st.lock() {
            if st.active.as_ref().is_some_and(|a| a.id == id) {
                st.active = None;
            }
            if let Some(j) = st.jobs.get_mut(id) {
                j.state = state;
            }
        }
        let s = self.state();
        if !matches!(s, HeadState::EStop | HeadState::Fault) {
            self.set_state(HeadState::Idle);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn info(state: JobState) -> JobInfo {
        JobInfo {
            state,
            readings: 0,
            leaks: 0,
        }
    }

    #[test]
    fn pages_newest_first_and_an_updated_job_keeps_its_place() {
        let mut t = JobTable::default();
        let n = JOBS_PER_PAGE as u32 + 2;
        for id in 1..=n {
            t.insert(id, info(JobState::Running));
        }
        t.insert(1, info(JobState::Done));
        let (first, more) = t.page(0);
        assert!(more);
        assert_eq!(first.len(), JOBS_PER_PAGE);
        assert_eq!(first[0].job_id, n);
        let (rest, more) = t.page(JOBS_PER_PAGE as u32);
        assert!(!more);
        let ids: Vec<u32> = rest.iter().map(|j| j.job_id).collect();
        assert_eq!(ids, [2, 1]);
        assert_eq!(rest[1].state, JobState::Done);
        assert!(t.page(n).0.is_empty());
    }
}
