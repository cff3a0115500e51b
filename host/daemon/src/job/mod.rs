//! The job executor: homing, depth scan, planning, gas scan (with online refinement), gas
//! image, leaks and report. Every reading and transition is journaled first; pauses (planner
//! `Stop`, E-stop, lost devices) stop the PTU and resume where the job was.
//!
//! This module runs a job from start (or from its replayed journal) to its end: the phases
//! and checkpoints. The scans over a list of segments are in [`scan`], flying one segment and
//! taking its samples in [`fly`], the report in [`report`]. Every plan a job flies is made
//! safe under the limits and keep-outs in force: a fresh one in [`Job::secure`], a resumed
//! one in [`Job::resecure`] (see [`crate::motion`]). Work dropped for safety ends the job
//! `incomplete`.

mod fly;
mod report;
mod scan;

use std::sync::Arc;
use std::time::Duration;

use apache_protocol::planner::{Event, HeadFault, HeadState, JobState};
use apache_protocol::ptu::{NackCode, PanTilt};
use apache_protocol::units::ppm_m_to_wire;
use tokio::sync::{broadcast, watch};
use tokio::time::Instant;
use tracing::Instrument;

use crate::devices::{LinkState, LrfSample, PtuError, RmldSample, Stamped};
use crate::journal::{JobKind, JobSpec, Journal, Record, Replay};
use crate::motion::{Motion, HOMING_TIMEOUT};
use crate::record::{Item, LogLevel, Recorder, RECORDING_FILE};
use crate::state::{Control, Inner};
use apache_analysis::planning::{
    self, path, DepthGrid, LevelParams, Reading, Refiner, Risk, RiskPlan, Segment,
};

/// The prefix of a fault that records planned work the job did not fly: a job with one
/// (journaled, so it survives a restart) ends `incomplete`, never `done`.
pub(crate) const DROPPED: &str = "dropped: ";

/// No telemetry arriving for this long means the PTU link is lost: the job pauses (100 Hz telemetry,
/// so 20 samples missing; with the 50 ms poll the job is paused within 250 ms).
const TELEMETRY_STALE: Duration = Duration::from_millis(200);

/// Total sweep length of `segs`, degrees (what the job measures along).
fn sweep_len(segs: &[Segment]) -> f64 {
    segs.iter()
        .map(|s| match *s {
            Segment::Sweep { from, to, .. } => crate::safety::dist(from, to),
            Segment::Slew { .. } => 0.0,
        })
        .sum()
}

/// Why the job stopped early.
enum Stop {
    Abort,
    Fail(String),
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Phase {
    Depth,
    Gas,
}

struct Job {
    inner: Arc<Inner>,
    spec: JobSpec,
    journal: Journal,
    control: watch::Receiver<Control>,
    motion: Motion,
    readings: Vec<Reading>,
    /// Readings `flushed..` are journaled but not yet synced/announced.
    flushed: usize,
    /// Journal index of `readings[0]`: readings lost to damaged records leave gaps in the
    /// indices, and new readings continue after the highest one.
    index_offset: u32,
    batch_since: Option<Instant>,
    faults: Vec<String>,
    scan_base_s: f64,
    scan_origin: Instant,
    scan_started: bool,
    depth_time_s: f64,
    /// How the depth map was made (a risk job's depth scan).
    depth_parts: Option<crate::journal::DepthParts>,
    planned_time_s: f64,
    grid: Option<DepthGrid>,
    filled: Vec<(usize, usize, f64)>,
    /// Ranges of the co-aligned LRF taken during the gas scan of a job without a depth scan
    /// (raster, confirm), so its leaks can still be placed in 3-D.
    beam_depth: Option<DepthGrid>,
    refiner: Option<Refiner>,
    /// Refinements asked for and not yet journaled (with the splice that flies them).
    pending_refined: Vec<crate::journal::Refined>,
    /// The LRF's latest ranges during a gas scan, oldest first (see [`Job::range_near`]).
    recent_ranges: std::collections::VecDeque<(Instant, Option<f64>)>,
    last_sample_pose: Option<[f64; 2]>,
    rmld_rx: broadcast::Receiver<Stamped<RmldSample>>,
    lrf_rx: broadcast::Receiver<Stamped<LrfSample>>,
    segments_done: usize,
    segments_total: usize,
    /// Planned work was dropped (see [`DROPPED`]).
    dropped: bool,
    /// The job's recording (`None`: disabled, or the file could not be created).
    recorder: Option<Recorder>,
    /// The sweep the next segment in the plan continues with, if the PTU can queue it
    /// behind the one being flown (set by the scan loop before each segment).
    lookahead: Option<Segment>,
    /// The sweep already queued on the PTU behind the one flown last.
    queued: Option<Segment>,
    /// RMLD sub-readings taken during blended turns between lines.
    turn_readings: usize,
    /// Why the risk job flies the raster instead of its risk plan (see
    /// [`planning::raster_if_shorter`]).
    fallback: Option<String>,
    /// When the PTU first and last refused a segment for want of a controller session
    /// (see `Job::recover`).
    no_session: Option<(Instant, Instant)>,
}

/// Brings a resumed job's refiner back to where the journal left it: every journaled reading
/// is fed again in order (the detector's background and evidence are rebuilt as they were),
/// as if on a high-risk line, which never triggers, except the readings that did trigger a
/// journaled refinement, fed as on a line of their journaled level so the refiner marks
/// their places done again and sizes their rasters as it did. A refinement triggered but never spliced into the plan is not restored: the
/// interrupted line is flown again and triggers it again.
fn restore_refiner(rf: &mut Refiner, replay: &Replay) {
    if replay.refined.is_empty() && replay.readings.is_empty() {
        return;
    }
    let triggers: std::collections::BTreeMap<u32, Risk> = replay
        .refined
        .iter()
        .map(|r| (r.reading, r.risk.unwrap_or(Risk::Low)))
        .collect();
    for (r, i) in replay.readings.iter().zip(&replay.reading_indices) {
        let risk = triggers.get(i).copied().unwrap_or(Risk::High);
        // The fine raster it returns is already in the journaled plan, and so is the end of
        // a fine raster stopped once it had bounded its source.
        let _ = rf.on_reading(r, risk);
        let _ = rf.take_stop();
    }
    let want: Vec<[f64; 2]> = replay.refined.iter().map(|r| r.center_deg).collect();
    if rf.refined() != want.as_slice() {
        tracing::warn!(
            journaled = want.len(),
            restored = rf.refined().len(),
            "the refiner's places differ from the journal's (damaged records?)"
        );
    } else if !want.is_empty() {
        tracing::info!(
            refinements = want.len(),
            "refiner restored from the journal"
        );
    }
}

/// Runs one job to its end (or until the task is aborted, which leaves it resumable).
pub(crate) async fn run(
    inner: Arc<Inner>,
    spec: JobSpec,
    replay: Replay,
    journal: Journal,
    control: watch::Receiver<Control>,
) {
    let span = tracing::info_span!("job", id = spec.job_id, strategy = spec.kind.strategy());
    async move {
        let resumed = replay.spec.is_some();
        tracing::info!(resumed, readings = replay.readings.len(), "job started");
        let recorder = start_recorder(&inner, &spec);
        let mut job = Job {
            motion: inner.motion.clone(),
            rmld_rx: inner.devices.rmld.subscribe(),
            lrf_rx: inner.devices.lrf.subscribe(),
            inner,
            journal,
            control,
            flushed: replay.readings.len(),
            readings: replay.readings.clone(),
            // Journal indices run ahead of the vector by the readings whose records were lost.
            index_offset: replay
                .next_reading_index
                .saturating_sub(replay.readings.len() as u32),
            batch_since: None,
            faults: {
                let mut f = replay.faults.clone();
                if replay.skipped_records > 0 {
                    f.push(format!(
                        "journal: {} damaged record(s) skipped on resume",
                        replay.skipped_records
                    ));
                }
                f
            },
            scan_base_s: replay.scan_time_s,
            scan_origin: Instant::now(),
            scan_started: false,
            depth_time_s: replay.depth_time_s.unwrap_or(0.0),
            depth_parts: replay.depth_parts.clone(),
            planned_time_s: replay.planned_time_s,
            grid: None,
            filled: Vec::new(),
            beam_depth: None,
            refiner: None,
            pending_refined: Vec::new(),
            recent_ranges: std::collections::VecDeque::new(),
            last_sample_pose: None,
            segments_done: replay.segments_done,
            segments_total: 0,
            dropped: replay.faults.iter().any(|f| f.starts_with(DROPPED)),
            lookahead: None,
            queued: None,
            turn_readings: 0,
            fallback: None,
            no_session: None,
            spec,
            recorder,
        };
        // A resumed job's recording starts afresh: it gets the journaled readings first
        // (before any motion, so waiting for room in the queue is harmless).
        if let Some(rec) = job.recorder.as_ref() {
            for (i, r) in job.readings.iter().enumerate() {
                rec.send_final(Item::Reading {
                    index: job.index_offset.saturating_add(i as u32),
                    reading: *r,
                });
            }
        }
        let result = job.execute(&replay).await;
        job.finish(result).await;
    }
    .instrument(span)
    .await
}

impl Job {
    fn id(&self) -> u32 {
        self.spec.job_id
    }

    /// Hands `item` to the recording (never waits; see [`Recorder::send`]).
    fn record(&self, item: Item) {
        if let Some(rec) = self.recorder.as_ref() {
            rec.send(item);
        }
    }

    fn journal(&mut self, r: &Record) -> Result<(), Stop> {
        self.journal.commit(r).map_err(|e| {
            self.inner.fault(HeadFault::Journal, true, &e.to_string());
            Stop::Fail(e.to_string())
        })
    }

    /// Logs, keeps (for the report) and journals a fault of the job.
    fn note_fault(&mut self, detail: String) -> Result<(), Stop> {
        tracing::warn!("{detail}");
        self.record(Item::Log {
            level: LogLevel::Warning,
            text: detail.clone(),
        });
        self.faults.push(detail.clone());
        self.journal(&Record::Fault { detail })
    }

    /// Notes planned work that will not be flown: the job ends `incomplete`.
    fn drop_work(&mut self, what: String) -> Result<(), Stop> {
        self.dropped = true;
        self.note_fault(format!("{DROPPED}{what}"))
    }

    /// Announces that `done` of `total` segments of `phase` are flown.
    fn progress(&self, phase: HeadState, done: usize, total: usize) {
        self.inner.event(Event::Progress {
            job_id: self.id(),
            phase,
            done: done as u32,
            total: total as u32,
        });
    }

    fn enter(&mut self, state: HeadState, phase: &str) -> Result<(), Stop> {
        self.journal(&Record::Phase {
            phase: phase.to_string(),
        })?;
        self.record(Item::Log {
            level: LogLevel::Info,
            text: format!("phase {phase}"),
        });
        self.inner.set_state(state);
        Ok(())
    }

    async fn execute(&mut self, replay: &Replay) -> Result<(), Stop> {
        self.checkpoint(HeadState::Homing, None).await?;
        self.home_if_needed().await?;
        let mut risk_plan: Option<RiskPlan> = None;
        let segments = match self.spec.kind.clone() {
            JobKind::Risk { adaptive } => {
                let grid = self.depth_scan(replay).await?;
                self.enter(HeadState::Planning, "planning")?;
                let (cfg, limits) = (self.spec.planner.clone(), *self.motion.limits());
                let g = grid.clone();
                let window = self.spec.window;
                let (rp, fallback) = blocking(move || {
                    let mut rp = planning::plan_risk(&g, &cfg, &limits)?;
                    // The same rule as `apache-head plan`: never longer than the raster.
                    let fallback = planning::raster_if_shorter(&rp.plan, &window, &cfg, &limits)?
                        .map(|(raster, why)| {
                            rp.plan = raster;
                            why
                        });
                    Ok::<_, planning::PlanError>((rp, fallback))
                })
                .map_err(|e| Stop::Fail(format!("planning failed: {e}")))?;
                if let Some(why) = &fallback {
                    tracing::warn!("{why}");
                    self.record(Item::Log {
                        level: LogLevel::Warning,
                        text: why.clone(),
                    });
                }
                self.fallback = fallback;
                if adaptive {
                    let mut rf =
                        Refiner::new(&self.spec.planner, &rp, Some(&grid), self.motion.limits());
                    restore_refiner(&mut rf, replay);
                    self.refiner = Some(rf);
                }
                self.record(Item::Cloud {
                    grid: Box::new(grid.clone()),
                    risk: Some(Box::new(rp.risk_map.clone())),
                });
                let segs = match &replay.segments {
                    Some(s) => self.resecure(s)?,
                    None => self.secure(&rp.plan.segments, rp.plan.estimated_time_s)?,
                };
                self.grid = Some(grid);
                risk_plan = Some(rp);
                segs
            }
            JobKind::Raster {
                spacing_deg,
                velocity_deg_s,
            } => {
                self.enter(HeadState::Planning, "planning")?;
                let p = LevelParams {
                    spacing_deg,
                    velocity_deg_s,
                };
                self.raster_plan(replay, &p)?
            }
            JobKind::Confirm { .. } => {
                self.enter(HeadState::Planning, "planning")?;
                let p = self
                    .spec
                    .planner
                    .level(Risk::High)
                    .ok_or_else(|| Stop::Fail("no high-risk parameters".into()))?;
                self.raster_plan(replay, &p)?
            }
        };
        self.enter(HeadState::GasScan, "gas_scan")?;
        self.gas_scan(segments, risk_plan.as_ref()).await?;
        let end = if self.dropped { "incomplete" } else { "done" };
        self.report(risk_plan.as_ref(), end).await;
        Ok(())
    }

    fn raster_plan(&mut self, replay: &Replay, p: &LevelParams) -> Result<Vec<Segment>, Stop> {
        if let Some(s) = &replay.segments {
            return self.resecure(s);
        }
        let plan = planning::plan_raster(&self.spec.window, p, self.motion.limits())
            .map_err(|e| Stop::Fail(format!("planning failed: {e}")))?;
        self.secure(&plan.segments, plan.estimated_time_s)
    }

    /// Makes the part of a journaled plan not yet flown safe again, under the limits and
    /// keep-outs in force now (the configuration may have changed since the job began),
    /// from the current pose; journals it as a splice so a later resume replays it. Sweep
    /// length lost to the current limits is dropped work.
    fn resecure(&mut self, segs: &[Segment]) -> Result<Vec<Segment>, Stop> {
        let done = self.segments_done.min(segs.len());
        let rest = &segs[done..];
        let start = self.motion.pose().unwrap_or([0.0, 0.0]);
        let safe = self
            .motion
            .secure(rest, start)
            .map_err(|e| Stop::Fail(format!("resumed plan cannot be made safe: {e}")))?;
        let lost = sweep_len(rest) - sweep_len(&safe);
        if lost > 0.05 {
            self.drop_work(format!(
                "resume: {lost:.1} deg of the remaining sweeps lie outside the limits or in \
                 keep-outs in force now"
            ))?;
        }
        self.journal(&Record::Splice {
            at: done,
            remove: rest.len(),
            insert: safe.clone(),
            refined: Vec::new(),
        })?;
        let mut out = segs[..done].to_vec();
        out.extend(safe);
        self.record(Item::Plan {
            segments: out.clone(),
            refinement: false,
        });
        Ok(out)
    }

    /// Makes a fresh gas-scan plan safe (keep-outs, limits) from the current pose through the
    /// motion gate and journals it. The depth scan and refinement call [`Motion::secure`]
    /// themselves; a resumed job's plan goes through [`Job::resecure`].
    fn secure(&mut self, segs: &[Segment], planned: f64) -> Result<Vec<Segment>, Stop> {
        let start = self.motion.pose().unwrap_or([0.0, 0.0]);
        let safe = self
            .motion
            .secure(segs, start)
            .map_err(|e| Stop::Fail(format!("plan cannot be made safe: {e}")))?;
        self.planned_time_s = path::estimate_time(&safe, start, self.motion.limits()).max(planned);
        let cap = self.inner.cfg.max_job_s;
        if self.planned_time_s.is_nan() || self.planned_time_s > cap {
            return Err(Stop::Fail(format!(
                "the plan would take {:.1} h, above max_job_s = {:.1} h",
                self.planned_time_s / 3600.0,
                cap / 3600.0
            )));
        }
        self.journal(&Record::Plan {
            segments: safe.clone(),
            planned_time_s: self.planned_time_s,
        })?;
        self.record(Item::Plan {
            segments: safe.clone(),
            refinement: false,
        });
        Ok(safe)
    }

    async fn home_if_needed(&mut self) -> Result<(), Stop> {
        if self.motion.homed() {
            return Ok(());
        }
        self.inner.set_state(HeadState::Homing);
        for attempt in 0..5 {
            match self.motion.home().await {
                Ok(()) | Err(PtuError::Nack(NackCode::Busy)) => {}
                Err(e) => {
                    tracing::warn!(error = %e, attempt, "home refused");
                    self.checkpoint(HeadState::Homing, None).await?;
                    continue;
                }
            }
            if self.motion.wait_homed(HOMING_TIMEOUT).await.is_ok() {
                return Ok(());
            }
            self.checkpoint(HeadState::Homing, None).await?;
        }
        Err(Stop::Fail("homing failed".into()))
    }

    /// Whether the job must pause now (and why).
    fn pause_reason(&self, phase: Option<Phase>) -> Option<&'static str> {
        let silence = Duration::from_secs_f64(self.inner.cfg.planner_silence_timeout_s);
        if *self.control.borrow() == Control::Run && self.inner.heartbeat.owner_silent(silence) {
            // Dead-man: the planner that runs the job is gone. The job waits for an
            // explicit Resume (from any link), not merely for that planner to speak again.
            self.inner.pause_job();
            return Some("planner silent");
        }
        let c = *self.control.borrow();
        if c != Control::Run {
            return Some("requested");
        }
        if matches!(self.inner.state(), HeadState::EStop | HeadState::Fault) {
            return Some("E-stop or fault");
        }
        let d = &self.inner.devices;
        // Liveness is when telemetry last arrived, not how old its sample was.
        let fresh = d
            .ptu
            .telemetry_arrived()
            .is_some_and(|t| Instant::now() - t < TELEMETRY_STALE);
        if d.ptu.link_state() != LinkState::Up || !fresh {
            return Some("PTU link down");
        }
        match phase {
            Some(Phase::Gas) if d.rmld.link_state() != LinkState::Up => Some("RMLD down"),
            Some(Phase::Gas) if d.rmld.latest().is_some_and(|s| s.sample.warming_up) => {
                Some("RMLD warming up")
            }
            Some(Phase::Depth) if d.lrf.link_state() != LinkState::Up => Some("LRF down"),
            _ => None,
        }
    }

    /// Waits while the job must pause (PTU stopped, state `Paused`); then re-enters `state`.
    async fn checkpoint(&mut self, state: HeadState, phase: Option<Phase>) -> Result<(), Stop> {
        let mut paused = false;
        // 50 ms polls: 500 ms of start-up grace for a PTU that has not sent telemetry yet.
        let mut startup_grace = 10u32;
        loop {
            if *self.control.borrow() == Control::Abort {
                return Err(Stop::Abort);
            }
            match self.pause_reason(phase) {
                None => {
                    if paused {
                        tracing::info!("job resumes");
                    }
                    if paused || self.inner.state() != state {
                        self.inner.set_state(state);
                    }
                    return Ok(());
                }
                Some(why) => {
                    // The firmware streams telemetry only on a link it has heard from, so before
                    // a job's first motion the PTU may be quiet until the next heartbeat: give it
                    // up to 500 ms (the heartbeat is 50 ms) before calling that a lost link.
                    let never_heard = why == "PTU link down" && !self.scan_started_or_depth();
                    if !paused && never_heard && startup_grace > 0 {
                        // Not yet a pause: poll again below.
                        startup_grace -= 1;
                    } else if !paused {
                        paused = true;
                        tracing::warn!(why, "job paused");
                        self.flush()?;
                        if why != "requested" && self.scan_started_or_depth() {
                            self.faults.push(format!("paused: {why}"));
                        }
                        // Paused before the stop: over a lost link the stop waits out
                        // its retries, and the state must not.
                        self.mark_paused();
                        let _ = self.motion.stop().await;
                    }
                }
            }
            tokio::select! {
                _ = self.control.changed() => {}
                _ = tokio::time::sleep(Duration::from_millis(50)) => {}
            }
        }
    }

    /// Shows the job paused (an E-stop or fault latched stays as it is).
    pub(super) fn mark_paused(&self) {
        if !matches!(self.inner.state(), HeadState::EStop | HeadState::Fault) {
            self.inner.set_state(HeadState::Paused);
        }
    }

    /// Whether motion has begun (pauses before that are just the devices coming up).
    fn scan_started_or_depth(&self) -> bool {
        self.scan_started || self.grid.is_some()
    }

    /// Syncs the journal, then announces the readings it made durable.
    fn flush(&mut self) -> Result<(), Stop> {
        if self.flushed == self.readings.len() {
            return Ok(());
        }
        if let Err(e) = self.journal.sync() {
            self.inner.fault(HeadFault::Journal, true, &e.to_string());
            return Err(Stop::Fail(e.to_string()));
        }
        for index in self.flushed..self.readings.len() {
            let r = self.readings[index];
            // A reading with no wire form (NaN from a damaged sample) stays in the journal
            // and the report but is not announced.
            let (Ok(pose), Ok(ppm_m_x10)) = (
                PanTilt::from_deg(r.pan_deg, r.tilt_deg),
                ppm_m_to_wire(r.ppm_m),
            ) else {
                tracing::warn!(index, "gas reading has no wire form; event skipped");
                continue;
            };
            self.inner.event(Event::GasReading {
                job_id: self.spec.job_id,
                index: self.index_offset.saturating_add(index as u32),
                time_ms: (r.time_s.max(0.0) * 1000.0).round() as u32,
                pose,
                ppm_m_x10,
            });
        }
        self.flushed = self.readings.len();
        self.batch_since = None;
        let n = self.readings.len() as u32;
        self.inner.update_job(self.spec.job_id, |j| j.readings = n);
        Ok(())
    }

    fn maybe_flush(&mut self) -> Result<(), Stop> {
        let pending = self.readings.len() - self.flushed;
        let old = self
            .batch_since
            .is_some_and(|t| Instant::now() - t >= Duration::from_millis(250));
        if pending >= self.inner.cfg.journal_batch || (pending > 0 && old) {
            self.flush()?;
        }
        Ok(())
    }

    async fn finish(&mut self, result: Result<(), Stop>) {
        let _ = self.flush();
        let (state, js) = match result {
            Ok(()) if self.dropped => ("incomplete", JobState::Incomplete),
            Ok(()) => ("done", JobState::Done),
            Err(Stop::Abort) => {
                let _ = self.motion.stop().await;
                self.report(None, "aborted").await;
                ("aborted", JobState::Aborted)
            }
            Err(Stop::Fail(why)) => {
                tracing::error!(why, "job failed");
                let _ = self.motion.stop().await;
                self.faults.push(why);
                self.report(None, "failed").await;
                ("failed", JobState::Failed)
            }
        };
        let _ = self.journal.commit(&Record::End {
            state: state.to_string(),
        });
        tracing::info!(state, readings = self.readings.len(), "job ended");
        if let Some(rec) = self.recorder.take() {
            // Once the job has stopped moving: finishing the file waits for the writer.
            match blocking(move || rec.finish()) {
                Ok(s) if s.dropped > 0 => tracing::warn!(
                    written = s.written,
                    dropped = s.dropped,
                    "recording finished; messages dropped (queue full)"
                ),
                Ok(s) => tracing::info!(written = s.written, "recording finished"),
                Err(e) => tracing::warn!(error = %e, "recording not finished"),
            }
        }
        self.inner.job_finished(self.id(), js);
    }
}

/// The job's recording in `<job dir>/recording.mcap`, unless disabled; a recording that
/// cannot be started is logged and the job runs without one.
fn start_recorder(inner: &Inner, spec: &JobSpec) -> Option<Recorder> {
    let cfg = &inner.cfg.recording;
    if !cfg.enabled {
        return None;
    }
    let path = inner.job_dir(spec.job_id).join(RECORDING_FILE);
    let head = spec.head.unwrap_or(inner.cfg.head);
    match Recorder::start(&inner.foxglove, &path, cfg.queue, spec, head) {
        Ok(r) => Some(r),
        Err(e) => {
            tracing::warn!(error = %e, "job runs without a recording");
            None
        }
    }
}

/// Runs CPU-heavy planning off the async workers when the runtime allows it.
fn blocking<T>(f: impl FnOnce() -> T) -> T {
    match tokio::runtime::Handle::try_current().map(|h| h.runtime_flavor()) {
        Ok(tokio::runtime::RuntimeFlavor::MultiThread) => tokio::task::block_in_place(f),
        _ => f(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::journal::Refined;
    use apache_analysis::planning::{PlannerConfig, PtuLimits, Window};

    /// Two coarse lines 1° apart over a hot spot, background 8 ppm·m with a small wiggle.
    fn lines() -> Vec<Reading> {
        let mut out = Vec::new();
        for (row, tilt) in [0.0, 1.0].into_iter().enumerate() {
            for k in 0..100 {
                let pan = -20.0 + 0.4 * k as f64;
                let hot = (pan - 0.2 * row as f64).abs() < 0.5;
                let wiggle = ((k * 7 + row * 3) % 11) as f64 * 0.2 - 1.0;
                let ppm = if hot { 400.0 } else { 8.0 + wiggle };
                out.push(Reading::at((row * 100 + k) as f64 * 0.05, pan, tilt, ppm));
            }
        }
        out
    }

    fn refiner() -> Refiner {
        let w = Window {
            pan_deg: [-20.0, 20.0],
            tilt_deg: [-10.0, 10.0],
        };
        Refiner::for_window(
            &PlannerConfig::default(),
            &w,
            None,
            &PtuLimits::default(),
            0,
        )
    }

    #[test]
    fn a_restored_refiner_continues_as_the_uninterrupted_one() {
        let rs = lines();
        let kill = 100;
        // Uninterrupted, noting what the journal would hold at the kill.
        let mut whole = refiner();
        let mut refined = Vec::new();
        let mut after = Vec::new();
        for (i, r) in rs.iter().enumerate() {
            let segs = whole.on_reading(r, Risk::Low);
            if i < kill && !segs.is_empty() {
                refined.push(Refined {
                    reading: i as u32 + 5,
                    center_deg: *whole.refined().last().unwrap(),
                    risk: Some(Risk::Low),
                });
            }
            if i >= kill {
                after.push(segs);
            }
        }
        assert_eq!(refined.len(), 1, "the first line refines once");
        // Journal indices need not start at 0 (here 5, 6, ...).
        let replay = Replay {
            readings: rs[..kill].to_vec(),
            reading_indices: (5..kill as u32 + 5).collect(),
            refined: refined.clone(),
            ..Replay::default()
        };
        let mut resumed = refiner();
        restore_refiner(&mut resumed, &replay);
        assert_eq!(resumed.refined(), &[refined[0].center_deg]);
        let again: Vec<Vec<Segment>> = rs[kill..]
            .iter()
            .map(|r| resumed.on_reading(r, Risk::Low))
            .collect();
        assert_eq!(
            again, after,
            "the second line, 1° away, is not refined again"
        );
        assert_eq!(resumed.refined(), whole.refined());
        // A refiner that forgot would fly the place a second time.
        let mut fresh = refiner();
        let twice = rs[kill..]
            .iter()
            .any(|r| !fresh.on_reading(r, Risk::Low).is_empty());
        assert!(twice, "the test must tell a forgetful refiner apart");
    }
}
