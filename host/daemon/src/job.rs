//! The job executor: homing, depth scan, planning, gas scan (with online refinement), gas
//! image, leaks and report. Every reading and transition is journaled first; pauses (planner
//! `Stop`, E-stop, lost devices) stop the PTU and resume where the job was.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use apache_protocol::planner::{Event, HeadFault, HeadState, JobState};
use apache_protocol::ptu::{PanTilt, PtuCommand, PtuState, StateFlags};
use apache_protocol::units::{deg_to_umdeg, m_to_mm, ppm_m_to_wire};
use tokio::sync::{broadcast, watch};
use tokio::time::Instant;
use tracing::Instrument;

use super::core::{wait_homed, Control, Inner};
use super::journal::{JobKind, JobSpec, Journal, Record, Replay};
use super::report::{self, Report, ReportLeak};
use super::safety::{Safety, SafetyError};
use crate::devices::{LinkState, LrfSample, Ptu, PtuError, RmldSample, Stamped};
use apache_analysis::planning::{
    self, path, DepthGrid, GasImage, LevelParams, Reading, Refiner, Risk, RiskPlan, Segment,
};

/// Why the job stopped early.
enum Stop {
    Abort,
    Fail(String),
}

/// Why one segment did not complete.
#[derive(Debug)]
enum SegError {
    Ptu(PtuError),
    Route(SafetyError),
    NoTelemetry,
    /// The motion did not end where it should, in time.
    NotThere,
}

impl From<PtuError> for SegError {
    fn from(e: PtuError) -> Self {
        SegError::Ptu(e)
    }
}

/// Why `fly` returned before the segment completed.
enum Interrupt {
    Pause,
    Refine(Vec<Segment>),
    Seg(SegError),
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
    ptu: Ptu,
    safety: Safety,
    readings: Vec<Reading>,
    /// Readings `flushed..` are journaled but not yet synced/announced.
    flushed: usize,
    /// Journal index of `readings[0]` minus 0: readings lost to damaged records leave gaps
    /// in the indices, and new readings continue after the highest one.
    index_offset: u32,
    batch_since: Option<Instant>,
    faults: Vec<String>,
    scan_base_s: f64,
    scan_origin: Instant,
    scan_started: bool,
    depth_time_s: f64,
    planned_time_s: f64,
    grid: Option<DepthGrid>,
    filled: Vec<(usize, usize, f64)>,
    /// Ranges of the co-aligned LRF taken during the gas scan of a job without a depth scan
    /// (raster, confirm), so its leaks can still be placed in 3-D.
    beam_depth: Option<DepthGrid>,
    refiner: Option<Refiner>,
    last_sample_pose: Option<[f64; 2]>,
    rmld_rx: broadcast::Receiver<Stamped<RmldSample>>,
    lrf_rx: broadcast::Receiver<Stamped<LrfSample>>,
    segments_done: usize,
    segments_total: usize,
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
        let mut job = Job {
            ptu: inner.devices.ptu.clone(),
            safety: inner.safety.clone(),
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
            planned_time_s: replay.planned_time_s,
            grid: None,
            filled: Vec::new(),
            beam_depth: None,
            refiner: None,
            last_sample_pose: None,
            segments_done: replay.segments_done,
            segments_total: 0,
            spec,
        };
        let result = job.execute(&replay).await;
        job.finish(result).await;
    }
    .instrument(span)
    .await
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

fn pose_of(s: &PtuState) -> [f64; 2] {
    let (p, t) = s.position.to_deg();
    [p, t]
}

impl Job {
    fn id(&self) -> u32 {
        self.spec.job_id
    }

    fn journal(&mut self, r: &Record) -> Result<(), Stop> {
        self.journal.commit(r).map_err(|e| {
            self.inner.fault(HeadFault::Journal, true, &e.to_string());
            Stop::Fail(e.to_string())
        })
    }

    fn enter(&mut self, state: HeadState, phase: &str) -> Result<(), Stop> {
        self.journal(&Record::Phase {
            phase: phase.to_string(),
        })?;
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
                let (cfg, limits) = (self.spec.planner.clone(), self.safety.limits);
                let g = grid.clone();
                let rp = blocking(move || planning::plan_risk(&g, &cfg, &limits))
                    .map_err(|e| Stop::Fail(format!("planning failed: {e}")))?;
                if adaptive {
                    self.refiner = Some(Refiner::new(
                        &self.spec.planner,
                        &rp,
                        Some(&grid),
                        &self.safety.limits,
                    ));
                }
                let segs = match &replay.segments {
                    Some(s) => s.clone(),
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
        self.report(risk_plan.as_ref(), "done").await;
        Ok(())
    }

    fn raster_plan(&mut self, replay: &Replay, p: &LevelParams) -> Result<Vec<Segment>, Stop> {
        if let Some(s) = &replay.segments {
            return Ok(s.clone());
        }
        let plan = planning::plan_raster(&self.spec.window, p, &self.safety.limits)
            .map_err(|e| Stop::Fail(format!("planning failed: {e}")))?;
        self.secure(&plan.segments, plan.estimated_time_s)
    }

    /// Makes the plan safe (keep-outs, limits) from the current pose and journals it.
    fn secure(&mut self, segs: &[Segment], planned: f64) -> Result<Vec<Segment>, Stop> {
        let start = self
            .ptu
            .latest()
            .map(|(_, s)| pose_of(&s))
            .unwrap_or([0.0, 0.0]);
        let safe = self
            .safety
            .secure_plan(segs, start)
            .map_err(|e| Stop::Fail(format!("plan cannot be made safe: {e}")))?;
        self.planned_time_s = path::estimate_time(&safe, start, &self.safety.limits).max(planned);
        self.journal(&Record::Plan {
            segments: safe.clone(),
            planned_time_s: self.planned_time_s,
        })?;
        Ok(safe)
    }

    async fn home_if_needed(&mut self) -> Result<(), Stop> {
        let homed = |s: &PtuState| s.flags.has(StateFlags::HOMED);
        if self.ptu.latest().is_some_and(|(_, s)| homed(&s)) {
            return Ok(());
        }
        self.inner.set_state(HeadState::Homing);
        for attempt in 0..5 {
            match self.ptu.command(PtuCommand::Home).await {
                Ok(()) | Err(PtuError::Nack(apache_protocol::ptu::NackCode::Busy)) => {}
                Err(e) => {
                    tracing::warn!(error = %e, attempt, "home refused");
                    self.checkpoint(HeadState::Homing, None).await?;
                    continue;
                }
            }
            if wait_homed(&self.inner.devices, Duration::from_secs(180))
                .await
                .is_ok()
            {
                return Ok(());
            }
            self.checkpoint(HeadState::Homing, None).await?;
        }
        Err(Stop::Fail("homing failed".into()))
    }

    /// Whether the job must pause now (and why).
    fn pause_reason(&self, phase: Option<Phase>) -> Option<&'static str> {
        let c = *self.control.borrow();
        if c != Control::Run {
            return Some("requested");
        }
        if matches!(self.inner.state(), HeadState::EStop | HeadState::Fault) {
            return Some("E-stop or fault");
        }
        let d = &self.inner.devices;
        let fresh = d
            .ptu
            .latest()
            .is_some_and(|(t, _)| Instant::now() - t < Duration::from_millis(500));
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
                        let _ = self.ptu.command(PtuCommand::Stop).await;
                        if !matches!(self.inner.state(), HeadState::EStop | HeadState::Fault) {
                            self.inner.set_state(HeadState::Paused);
                        }
                    }
                }
            }
            tokio::select! {
                _ = self.control.changed() => {}
                _ = tokio::time::sleep(Duration::from_millis(50)) => {}
            }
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
            self.inner.event(Event::GasReading {
                job_id: self.spec.job_id,
                index: self.index_offset.saturating_add(index as u32),
                time_ms: (r.time_s.max(0.0) * 1000.0).round() as u32,
                pose: PanTilt::from_deg(r.pan_deg, r.tilt_deg),
                ppm_m_x10: ppm_m_to_wire(r.ppm_m),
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

    async fn depth_scan(&mut self, replay: &Replay) -> Result<DepthGrid, Stop> {
        let mut grid = DepthGrid::for_window(&self.spec.window, self.spec.depth_step_deg);
        for &(c, r, v) in &replay.depth_cells {
            if c < grid.cols && r < grid.rows {
                grid.set(c, r, Some(v));
            }
        }
        if replay.depth_time_s.is_some() {
            return Ok(grid);
        }
        self.enter(HeadState::DepthScan, "depth_scan")?;
        let step = grid.step_deg;
        let l = &self.safety.limits;
        // One LRF reading per cell along a row: step × rate, with a margin for jitter.
        let v = (step * self.inner.cfg.lrf_rate_hz * 0.8).min(l.max_vel_deg_s * 0.9);
        let mut rows = Vec::new();
        for r in 0..grid.rows {
            if replay.depth_rows.contains(&r) {
                continue;
            }
            let (p0, t) = grid.angles(0, r);
            let (p1, _) = grid.angles(grid.cols.saturating_sub(1), r);
            let (a, b) = if rows.len() % 2 == 0 {
                (p0, p1)
            } else {
                (p1, p0)
            };
            rows.push(Segment::Sweep {
                from: [a, t],
                to: [b, t],
                velocity_deg_s: v,
                risk: Risk::Medium,
                region: r,
            });
        }
        let start = self
            .ptu
            .latest()
            .map(|(_, s)| pose_of(&s))
            .unwrap_or([0.0, 0.0]);
        let segs = self
            .safety
            .secure_plan(&rows, start)
            .map_err(|e| Stop::Fail(format!("depth scan cannot be made safe: {e}")))?;
        self.grid = Some(grid);
        let t0 = Instant::now();
        let mut segs = segs;
        let mut i = 0;
        while i < segs.len() {
            self.checkpoint(HeadState::DepthScan, Some(Phase::Depth))
                .await?;
            match self.fly(segs[i], Phase::Depth).await {
                Ok(()) => {
                    if let Segment::Sweep { region: row, .. } = segs[i] {
                        let last_of_row = !segs[i + 1..]
                            .iter()
                            .any(|s| matches!(s, Segment::Sweep { region, .. } if *region == row));
                        if last_of_row {
                            let cells = std::mem::take(&mut self.filled);
                            self.journal(&Record::DepthRow { row, cells })?;
                        }
                    }
                    self.inner.event(Event::Progress {
                        job_id: self.id(),
                        phase: HeadState::DepthScan,
                        done: (i + 1) as u32,
                        total: segs.len() as u32,
                    });
                    i += 1;
                }
                Err(int) => {
                    if self.recover(&mut segs, i, int).await? {
                        i += 1;
                    }
                }
            }
        }
        self.depth_time_s += (Instant::now() - t0).as_secs_f64();
        self.journal(&Record::DepthDone {
            time_s: self.depth_time_s,
        })?;
        self.grid
            .take()
            .ok_or_else(|| Stop::Fail("depth grid lost".into()))
    }

    async fn gas_scan(
        &mut self,
        mut segs: Vec<Segment>,
        _rp: Option<&RiskPlan>,
    ) -> Result<(), Stop> {
        self.scan_origin = Instant::now();
        self.scan_started = true;
        if self.grid.is_none() && self.beam_depth.is_none() {
            self.beam_depth = Some(DepthGrid::for_window(
                &self.spec.window,
                self.spec.depth_step_deg,
            ));
        }
        let mut i = self.segments_done.min(segs.len());
        self.segments_total = segs.len();
        while i < segs.len() {
            self.checkpoint(HeadState::GasScan, Some(Phase::Gas))
                .await?;
            match self.fly(segs[i], Phase::Gas).await {
                Ok(()) => {
                    self.flush()?;
                    self.journal(&Record::SegmentDone { index: i })?;
                    self.journal(&Record::ScanTime {
                        time_s: self.scan_time(),
                    })?;
                    self.segments_done = i + 1;
                    self.inner.event(Event::Progress {
                        job_id: self.id(),
                        phase: HeadState::GasScan,
                        done: (i + 1) as u32,
                        total: segs.len() as u32,
                    });
                    i += 1;
                }
                Err(Interrupt::Refine(new)) => {
                    let _ = self.ptu.command(PtuCommand::Stop).await;
                    self.flush()?;
                    let here = self.last_sample_pose.unwrap_or([0.0, 0.0]);
                    let safe = self.safety.secure_plan(&new, here).unwrap_or_default();
                    let mut insert = safe;
                    if let Some(rest) = self.remainder(segs[i]) {
                        insert.push(rest);
                    }
                    tracing::info!(inserted = insert.len(), "refinement inserted");
                    self.splice(&mut segs, i, insert)?;
                }
                Err(int) => {
                    if self.recover(&mut segs, i, int).await? {
                        self.journal(&Record::SegmentDone { index: i })?;
                        self.segments_done = i + 1;
                        i += 1;
                    }
                }
            }
            self.segments_total = segs.len();
        }
        self.flush()?;
        self.journal(&Record::ScanTime {
            time_s: self.scan_time(),
        })?;
        Ok(())
    }

    /// The gas scan's duration: first motion to last reading.
    fn scan_time(&self) -> f64 {
        self.readings
            .last()
            .map(|r| r.time_s)
            .unwrap_or(0.0)
            .max(self.scan_base_s)
    }

    fn splice(
        &mut self,
        segs: &mut Vec<Segment>,
        at: usize,
        insert: Vec<Segment>,
    ) -> Result<(), Stop> {
        self.journal(&Record::Splice {
            at,
            remove: 1,
            insert: insert.clone(),
        })?;
        segs.splice(at..at + 1, insert);
        Ok(())
    }

    /// What is left of a sweep after an interruption: from the last good sample's pose
    /// (backed off a little for overlap) to its end. `None` when nothing is left.
    fn remainder(&self, seg: Segment) -> Option<Segment> {
        match seg {
            Segment::Slew { .. } => Some(seg),
            Segment::Sweep {
                from,
                to,
                velocity_deg_s,
                risk,
                region,
            } => {
                let len = dist(from, to);
                let Some(p) = self.last_sample_pose else {
                    return Some(seg);
                };
                if len < 1e-9 {
                    return None;
                }
                let d = [(to[0] - from[0]) / len, (to[1] - from[1]) / len];
                let s = ((p[0] - from[0]) * d[0] + (p[1] - from[1]) * d[1]).clamp(0.0, len);
                let s = (s - 0.2).max(0.0);
                if len - s < 0.1 {
                    return None;
                }
                Some(Segment::Sweep {
                    from: [from[0] + d[0] * s, from[1] + d[1] * s],
                    to,
                    velocity_deg_s,
                    risk,
                    region,
                })
            }
        }
    }

    /// Handles an interrupted segment; returns whether the segment counts as done (skipped).
    async fn recover(
        &mut self,
        segs: &mut Vec<Segment>,
        i: usize,
        int: Interrupt,
    ) -> Result<bool, Stop> {
        let _ = self.ptu.command(PtuCommand::Stop).await;
        self.flush()?;
        let seg = segs[i];
        match int {
            Interrupt::Pause
            | Interrupt::Seg(SegError::Ptu(PtuError::Timeout | PtuError::Disconnected))
            | Interrupt::Seg(SegError::NotThere | SegError::NoTelemetry) => {
                match self.remainder(seg) {
                    Some(rest) if rest != seg => self.splice(segs, i, vec![rest])?,
                    Some(_) => {}
                    None => return Ok(true),
                }
                if !matches!(int, Interrupt::Pause) {
                    // Give a flaky link a moment before the retry.
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
                Ok(false)
            }
            Interrupt::Seg(SegError::Ptu(PtuError::Nack(code))) => {
                use apache_protocol::ptu::NackCode as N;
                match code {
                    N::NotHomed => {
                        self.home_if_needed().await?;
                        Ok(false)
                    }
                    N::Busy | N::BadFrame => {
                        tokio::time::sleep(Duration::from_millis(100)).await;
                        Ok(false)
                    }
                    N::FaultActive => {
                        // The monitor latches Fault; checkpoint waits for ClearEStop + Resume.
                        tokio::time::sleep(Duration::from_millis(100)).await;
                        Ok(false)
                    }
                    other => {
                        let f = format!("segment {i} refused by the PTU ({other:?}); skipped");
                        tracing::warn!("{f}");
                        self.faults.push(f.clone());
                        self.journal(&Record::Fault { detail: f })?;
                        Ok(true)
                    }
                }
            }
            Interrupt::Seg(SegError::Ptu(PtuError::DriverGone)) => {
                Err(Stop::Fail("PTU driver stopped".into()))
            }
            Interrupt::Seg(SegError::Route(e)) => {
                let f = format!("segment {i} unreachable ({e}); skipped");
                tracing::warn!("{f}");
                self.faults.push(f.clone());
                self.journal(&Record::Fault { detail: f })?;
                Ok(true)
            }
            Interrupt::Refine(_) => Ok(false),
        }
    }

    /// Flies one segment while collecting the phase's samples.
    async fn fly(&mut self, seg: Segment, phase: Phase) -> Result<(), Interrupt> {
        let sweeping = Arc::new(AtomicBool::new(false));
        self.last_sample_pose = None;
        let motion = fly_motion(self.ptu.clone(), self.safety.clone(), seg, sweeping.clone());
        tokio::pin!(motion);
        // Samples that arrived between segments are stale.
        self.rmld_rx = self.rmld_rx.resubscribe();
        self.lrf_rx = self.lrf_rx.resubscribe();
        let mut tick = tokio::time::interval(Duration::from_millis(50));
        let risk = match seg {
            Segment::Sweep { risk, .. } => risk,
            Segment::Slew { .. } => Risk::Out,
        };
        loop {
            tokio::select! {
                r = &mut motion => {
                    return r.map_err(Interrupt::Seg);
                }
                s = self.rmld_rx.recv(), if phase == Phase::Gas => {
                    let Ok(s) = s else { continue };
                    if !sweeping.load(Ordering::Relaxed) {
                        continue;
                    }
                    if let Some(refine) = self.on_rmld(&s, risk).map_err(|_| Interrupt::Pause)? {
                        return Err(Interrupt::Refine(refine));
                    }
                }
                s = self.lrf_rx.recv(), if phase == Phase::Depth || self.beam_depth.is_some() => {
                    let Ok(s) = s else { continue };
                    if phase == Phase::Gas {
                        self.on_beam_range(&s);
                    } else if sweeping.load(Ordering::Relaxed) {
                        self.on_lrf(&s);
                    }
                }
                _ = tick.tick() => {
                    if self.maybe_flush().is_err() || self.pause_reason(Some(phase)).is_some() {
                        return Err(Interrupt::Pause);
                    }
                }
            }
        }
    }

    fn on_lrf(&mut self, s: &Stamped<LrfSample>) {
        let Some(range) = s.sample.range_m else {
            return;
        };
        let Some(p) = self.ptu.pose_at(s.taken) else {
            return;
        };
        self.last_sample_pose = Some(p);
        let Some(g) = self.grid.as_mut() else { return };
        if let Some((c, r)) = g.cell_of(p[0], p[1]) {
            if g.get(c, r).is_none() {
                g.set(c, r, Some(range));
                self.filled.push((c, r, range));
            }
        }
    }

    /// Bins one LRF range taken during a gas scan into `beam_depth` (first range per cell).
    fn on_beam_range(&mut self, s: &Stamped<LrfSample>) {
        let (Some(range), Some(p)) = (s.sample.range_m, self.ptu.pose_at(s.taken)) else {
            return;
        };
        let Some(g) = self.beam_depth.as_mut() else {
            return;
        };
        if let Some((c, r)) = g.cell_of(p[0], p[1]) {
            if g.get(c, r).is_none() {
                g.set(c, r, Some(range));
            }
        }
    }

    /// Tags, journals and buffers the sub-readings of one RMLD sample; returns refinement
    /// segments when the refiner asks for them.
    fn on_rmld(
        &mut self,
        s: &Stamped<RmldSample>,
        risk: Risk,
    ) -> Result<Option<Vec<Segment>>, Stop> {
        if !s.sample.valid {
            return Ok(None);
        }
        let period = self.inner.devices.rmld.config().period();
        let times = s.sample.sub_times(s.taken, period);
        let mut refine = None;
        for (t, &v) in times.into_iter().zip(&s.sample.ppm_m) {
            let Some(p) = self.ptu.pose_at(t) else {
                continue;
            };
            let time_s =
                self.scan_base_s + t.saturating_duration_since(self.scan_origin).as_secs_f64();
            let r = Reading {
                time_s,
                pan_deg: p[0],
                tilt_deg: p[1],
                ppm_m: v,
            };
            let index = self.index_offset.saturating_add(self.readings.len() as u32);
            self.journal
                .append(&Record::Reading { index, reading: r })
                .map_err(|e| Stop::Fail(e.to_string()))?;
            self.readings.push(r);
            self.batch_since.get_or_insert_with(Instant::now);
            self.last_sample_pose = Some(p);
            if let Some(rf) = self.refiner.as_mut() {
                let segs = rf.on_reading(&r, risk);
                if !segs.is_empty() && refine.is_none() {
                    refine = Some(segs);
                }
            }
        }
        self.maybe_flush()?;
        Ok(refine)
    }

    async fn report(&mut self, rp: Option<&RiskPlan>, state: &str) {
        let depth = self
            .grid
            .clone()
            .or_else(|| self.beam_depth.clone())
            .or_else(|| {
                rp.map(|_| DepthGrid::for_window(&self.spec.window, self.spec.depth_step_deg))
            });
        let cfg = self.spec.planner.clone();
        let window = self.spec.window;
        let readings = self.readings.clone();
        let gas = blocking(move || GasImage::build(&readings, &window, &cfg, depth.as_ref()));
        let head = self.inner.cfg.head;
        let leaks: Vec<ReportLeak> = gas
            .leaks()
            .iter()
            .map(|l| ReportLeak {
                pan_deg: l.pan_deg,
                tilt_deg: l.tilt_deg,
                position_m: l.position_m.map(|p| head.to_world(p)),
                peak_ppm_m: l.peak_ppm_m,
            })
            .collect();
        for l in &leaks {
            self.inner.event(Event::LeakFound {
                job_id: self.id(),
                pose: PanTilt::from_deg(l.pan_deg, l.tilt_deg),
                peak_ppm_m_x10: ppm_m_to_wire(l.peak_ppm_m),
                position_mm: l
                    .position_m
                    .map(|p| [m_to_mm(p[0]), m_to_mm(p[1]), m_to_mm(p[2])]),
            });
        }
        let n_leaks = leaks.len() as u16;
        self.inner.update_job(self.id(), |j| j.leaks = n_leaks);
        let confirm = match self.spec.kind {
            JobKind::Confirm { center } => Some(center),
            _ => None,
        };
        let peak = leaks
            .iter()
            .map(|l| l.peak_ppm_m)
            .fold(gas.max_excess(), f64::max);
        let report = Report {
            job_id: self.id(),
            strategy: self.spec.kind.strategy().to_owned(),
            state: state.to_string(),
            scan_time_s: self.scan_time(),
            depth_scan_time_s: self.depth_time_s,
            planned_time_s: self.planned_time_s,
            samples: self.readings.len(),
            regions: rp
                .map(|rp| rp.plan.regions.iter().map(report::region).collect())
                .unwrap_or_default(),
            leaks,
            window: report::window(&self.spec.window),
            faults: self.faults.clone(),
            segments_done: self.segments_done,
            segments_total: self.segments_total,
            confirmed: confirm.map(|_| n_leaks > 0),
            peak_ppm_m: confirm.map(|_| peak),
            center_deg: confirm,
        };
        let errors = report::write_all(
            &self.inner.job_dir(self.id()),
            &report,
            &self.readings,
            &gas,
            rp,
        );
        for e in errors {
            tracing::warn!(error = %e, "report file not written");
        }
    }

    async fn finish(&mut self, result: Result<(), Stop>) {
        let _ = self.flush();
        let (state, js) = match result {
            Ok(()) => ("done", JobState::Done),
            Err(Stop::Abort) => {
                let _ = self.ptu.command(PtuCommand::Stop).await;
                self.report(None, "aborted").await;
                ("aborted", JobState::Aborted)
            }
            Err(Stop::Fail(why)) => {
                tracing::error!(why, "job failed");
                let _ = self.ptu.command(PtuCommand::Stop).await;
                self.faults.push(why);
                self.report(None, "failed").await;
                ("failed", JobState::Failed)
            }
        };
        let _ = self.journal.commit(&Record::End {
            state: state.to_string(),
        });
        tracing::info!(state, readings = self.readings.len(), "job ended");
        self.inner.job_finished(self.id(), js);
    }
}

/// Runs CPU-heavy planning off the async workers when the runtime allows it.
fn blocking<T>(f: impl FnOnce() -> T) -> T {
    match tokio::runtime::Handle::try_current().map(|h| h.runtime_flavor()) {
        Ok(tokio::runtime::RuntimeFlavor::MultiThread) => tokio::task::block_in_place(f),
        _ => f(),
    }
}

/// Moves to `p` at full speed and waits until the PTU rests there.
async fn move_to(ptu: &Ptu, safety: &Safety, p: [f64; 2]) -> Result<(), SegError> {
    let l = &safety.limits;
    let from = ptu
        .latest()
        .map(|(_, s)| pose_of(&s))
        .ok_or(SegError::NoTelemetry)?;
    let t0 = Instant::now();
    ptu.command(PtuCommand::MoveTo {
        target: PanTilt::from_deg(p[0], p[1]),
        max_vel: deg_to_umdeg(l.max_vel_deg_s),
        max_acc: deg_to_umdeg(l.max_acc_deg_s2),
        sync: true,
    })
    .await?;
    let timeout = Duration::from_secs_f64(path::slew_time(from, p, l) * 2.0 + 3.0);
    ptu.wait_for(t0, timeout, |s| {
        !s.flags.has(StateFlags::MOVING) && dist(pose_of(s), p) < 0.15
    })
    .await
    .map(|_| ())
    .map_err(|e| match e {
        PtuError::Timeout => SegError::NotThere,
        e => SegError::Ptu(e),
    })
}

/// The PTU motion of one segment (routed around keep-outs); `sweeping` is set while the
/// constant-velocity pass is being flown.
async fn fly_motion(
    ptu: Ptu,
    safety: Safety,
    seg: Segment,
    sweeping: Arc<AtomicBool>,
) -> Result<(), SegError> {
    let here = || {
        ptu.latest()
            .map(|(_, s)| pose_of(&s))
            .ok_or(SegError::NoTelemetry)
    };
    match seg {
        Segment::Slew { to } => {
            for w in safety.route(here()?, to).map_err(SegError::Route)? {
                move_to(&ptu, &safety, w).await?;
            }
            Ok(())
        }
        Segment::Sweep {
            from,
            to,
            velocity_deg_s,
            ..
        } => {
            let l = safety.limits;
            let v = velocity_deg_s.min(l.max_vel_deg_s);
            let (ramp_in, ramp_out) = path::ramp_points(from, to, v, &l);
            if dist(here()?, ramp_in) > 0.05 {
                for w in safety.route(here()?, ramp_in).map_err(SegError::Route)? {
                    move_to(&ptu, &safety, w).await?;
                }
            }
            let t0 = Instant::now();
            ptu.command(PtuCommand::Sweep {
                from: PanTilt::from_deg(from[0], from[1]),
                to: PanTilt::from_deg(to[0], to[1]),
                velocity: deg_to_umdeg(v),
            })
            .await?;
            sweeping.store(true, Ordering::Relaxed);
            let t = dist(from, to) / v.max(1e-3) + 2.0 * v / l.max_acc_deg_s2;
            let r = ptu
                .wait_for(t0, Duration::from_secs_f64(t * 1.5 + 3.0), |s| {
                    !s.flags.has(StateFlags::MOVING) && dist(pose_of(s), ramp_out) < 0.3
                })
                .await;
            sweeping.store(false, Ordering::Relaxed);
            r.map(|_| ()).map_err(|e| match e {
                PtuError::Timeout => SegError::NotThere,
                e => SegError::Ptu(e),
            })
        }
    }
}
