//! Job requests: start (fresh or resumed from the journal), abort, resume, report chunks and
//! the job list. The job itself runs in [`crate::job`].

use std::sync::Arc;

use apache_protocol::planner::{
    nack, HeadFault, HeadState, JobState, NackCode, ReportPart, ResponseBody, REPORT_CHUNK,
};
use tokio::sync::watch;

use super::{ok, poisoned};
use crate::journal::{JobSpec, Journal, Record, Replay};
use crate::state::{ActiveJob, Control, Inner, JobInfo};

impl Inner {
    /// Starts (or resumes, with a non-empty replay) a job task.
    pub(super) fn start_job(self: &Arc<Self>, spec: JobSpec, replay: Replay) -> ResponseBody {
        if let Err(n) = self.require_idle() {
            return n.into();
        }
        if let Some(p) = self.motion.pose() {
            if !self.motion.safety().within_limits(p) {
                // Narrowed limits at a restart: no job flies from outside them; the operator
                // brings the head back (GoTo inside, or Home) and starts or resumes again.
                tracing::warn!(
                    pan_deg = p[0],
                    tilt_deg = p[1],
                    "head outside the soft limits in force; jobs refused until it is moved inside"
                );
                return nack(
                    NackCode::OutOfLimits,
                    "head outside the soft limits; GoTo a pose inside them (or Home) first",
                );
            }
        }
        let id = spec.job_id;
        let fresh = replay.spec.is_none();
        let opened = Journal::open(&self.job_dir(id)).and_then(|mut j| {
            if fresh {
                j.commit(&Record::Start {
                    spec: Box::new(spec.clone()),
                })?;
            }
            Ok(j)
        });
        let journal = match opened {
            Ok(j) => j,
            Err(e) => {
                self.fault(HeadFault::Journal, true, &e.to_string());
                return nack(NackCode::DeviceFault, "journal not writable");
            }
        };
        let (control, control_rx) = watch::channel(Control::Run);
        let me = self.clone();
        let readings = replay.readings.len() as u32;
        let Ok(mut st) = self.st.lock() else {
            return poisoned();
        };
        if st.active.is_some() {
            return nack(NackCode::Busy, "another job is active");
        }
        let task = tokio::spawn(crate::job::run(me, spec, replay, journal, control_rx));
        self.track(task.abort_handle());
        // The link that started the job owns it: its silence pauses the job.
        self.heartbeat.adopt();
        st.active = Some(ActiveJob {
            id,
            control,
            task: task.abort_handle(),
        });
        st.jobs.insert(
            id,
            JobInfo {
                state: JobState::Running,
                readings,
                leaks: 0,
            },
        );
        ResponseBody::JobStarted { job_id: id }
    }

    pub(super) fn abort(self: &Arc<Self>, id: u32) -> ResponseBody {
        let Ok(mut st) = self.st.lock() else {
            return poisoned();
        };
        if let Some(a) = st.active.as_ref().filter(|a| a.id == id) {
            a.control.send_replace(Control::Abort);
            return ok();
        }
        match st.jobs.get_mut(id) {
            None => nack(NackCode::UnknownJob, "no such job"),
            Some(j) if j.state == JobState::Resumable => {
                match Journal::open(&self.job_dir(id)).and_then(|mut jr| {
                    jr.commit(&Record::End {
                        state: "aborted".into(),
                    })
                }) {
                    Ok(()) => {
                        j.state = JobState::Aborted;
                        ok()
                    }
                    Err(e) => nack(NackCode::DeviceFault, &e.to_string()),
                }
            }
            Some(_) => nack(NackCode::InvalidState, "job already ended"),
        }
    }

    /// Resumes the paused active job, or restarts a `Resumable` one from its journal.
    pub(super) fn resume(self: &Arc<Self>, id: u32) -> ResponseBody {
        let state = self.state();
        let info = {
            let Ok(st) = self.st.lock() else {
                return poisoned();
            };
            if let Some(a) = st.active.as_ref() {
                if a.id != id {
                    return nack(NackCode::InvalidState, "another job is active");
                }
                if matches!(state, HeadState::EStop | HeadState::Fault) {
                    return nack(NackCode::InvalidState, "clear the E-stop or fault first");
                }
                let changed = a.switch(Control::Pause, Control::Run);
                if changed {
                    // Whoever resumes a paused job owns it from now on.
                    self.heartbeat.adopt();
                }
                return if changed || state != HeadState::Paused {
                    ok()
                } else {
                    nack(NackCode::InvalidState, "job is not paused")
                };
            }
            st.jobs.get(id).copied()
        };
        match info {
            None => nack(NackCode::UnknownJob, "no such job"),
            Some(j) if j.state == JobState::Resumable => {
                let replay = match Replay::load(&Journal::path_for(&self.job_dir(id))) {
                    Ok(r) => r,
                    Err(e) => return nack(NackCode::DeviceFault, &e.to_string()),
                };
                let Some(spec) = replay.spec.clone() else {
                    return nack(NackCode::DeviceFault, "journal has no start record");
                };
                // The replay carries the journaled plan: the job secures what is left of it
                // again under the limits and keep-outs in force (see `crate::motion`).
                match self.start_job(spec, replay) {
                    ResponseBody::JobStarted { .. } => ok(),
                    other => other,
                }
            }
            Some(_) => nack(NackCode::InvalidState, "job is not resumable"),
        }
    }

    pub(super) fn report_chunk(&self, id: u32, part: ReportPart, offset: u32) -> ResponseBody {
        let known = self.st.lock().map(|s| s.jobs.contains(id)).unwrap_or(false);
        if !known {
            return nack(NackCode::UnknownJob, "no such job");
        }
        let name = match part {
            ReportPart::Json => "report.json",
            ReportPart::GasImage => "gas.png",
            ReportPart::RiskMap => "risk.png",
        };
        let Ok(data) = std::fs::read(self.job_dir(id).join(name)) else {
            return nack(NackCode::InvalidState, "report part not available (yet)");
        };
        let total = data.len() as u32;
        if offset > total {
            return nack(NackCode::InvalidArgument, "offset past the end");
        }
        let start = offset as usize;
        let end = (start + REPORT_CHUNK).min(data.len());
        ResponseBody::ReportChunk {
            job_id: id,
            part,
            offset,
            total,
            data: heapless::Vec::from_slice(&data[start..end]).unwrap_or_default(),
        }
    }

    pub(super) fn list_jobs(&self, start: u32) -> ResponseBody {
        let Ok(st) = self.st.lock() else {
            return poisoned();
        };
        let (jobs, more) = st.jobs.page(start);
        ResponseBody::Jobs { jobs, more }
    }
}
