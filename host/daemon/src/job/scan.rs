//! The two scans over a list of segments: the depth scan (depth camera frames, LRF rows for
//! what the camera could not range, or one LRF sweep per grid row) and
//! the gas scan (the plan, with refinements and remainders spliced in as it goes), and the
//! recovery of a segment that did not complete.

use std::time::Duration;

use apache_analysis::planning::{path, DepthGrid, Risk, RiskPlan, Segment};
use apache_protocol::planner::HeadState;
use tokio::time::Instant;

use super::fly::{Interrupt, SegError};
use super::{Job, Phase, Stop};
use crate::config::DepthSource;
use crate::devices::depthcam::{camera_poses, cells_from_points};
use crate::devices::{DepthCamera, PtuError};
use crate::journal::{DepthParts, Record, Replay};
use crate::safety::dist;

/// How long a segment refused for want of a controller session is retried.
const NO_SESSION_WAIT: Duration = Duration::from_secs(3);

impl Job {
    /// Makes the depth grid of the window from the configured source (see
    /// [`DepthSource`]): depth camera frames at as few poses as its field of view allows,
    /// then LRF rows where needed. Work a replay finished (camera poses, rows) is not done
    /// again.
    pub(super) async fn depth_scan(&mut self, replay: &Replay) -> Result<DepthGrid, Stop> {
        let mut grid = DepthGrid::for_window(&self.spec.window, self.spec.depth_step_deg);
        for &(c, r, v) in &replay.depth_cells {
            if c < grid.cols && r < grid.rows {
                grid.set(c, r, Some(v));
            }
        }
        if replay.depth_time_s.is_some() {
            self.depth_parts = replay.depth_parts.clone();
            return Ok(grid);
        }
        self.enter(HeadState::DepthScan, "depth_scan")?;
        let source = self.inner.cfg.depth_source;
        let cam = self.inner.devices.depthcam.clone();
        // A resumed job counts the camera work its journal holds (its time is not known).
        let mut parts = DepthParts {
            poses: replay.depth_frames.len(),
            frames: replay.camera_frames,
            ..DepthParts::default()
        };
        let t_all = Instant::now();
        // The camera's cells alone (a resumed job's grid also holds LRF cells).
        let mut camera_grid = grid.clone();
        camera_grid.ranges_m.iter_mut().for_each(|v| *v = None);
        for &(c, r, v) in &replay.camera_cells {
            camera_grid.set(c, r, Some(v));
        }
        let camera_ok = match (source, cam) {
            (DepthSource::Lrf, _) => false,
            (DepthSource::Camera, None) => {
                return Err(Stop::Fail(
                    "depth_source = camera but the head has no depth camera".into(),
                ))
            }
            (DepthSource::Auto, None) => false,
            (_, Some(cam)) => {
                self.grid = Some(grid);
                let t0 = Instant::now();
                let ok = self
                    .camera_scan(cam.as_ref(), replay, &mut camera_grid, &mut parts)
                    .await?;
                parts.camera_time_s += (Instant::now() - t0).as_secs_f64();
                grid = self
                    .grid
                    .take()
                    .ok_or_else(|| Stop::Fail("depth grid lost".into()))?;
                if !ok && source == DepthSource::Camera {
                    return Err(Stop::Fail("the depth camera gave no usable frame".into()));
                }
                ok
            }
        };
        parts.camera_cells = camera_grid.ranges_m.iter().flatten().count();
        let lrf_cells_before = grid.ranges_m.iter().flatten().count();
        let t_lrf = Instant::now();
        match (source, camera_ok) {
            (DepthSource::Camera, _) => {}
            (DepthSource::Auto, true) => {
                let gaps = gap_spans(&camera_grid);
                parts.gap_cells = camera_grid.ranges_m.iter().filter(|v| v.is_none()).count();
                grid = self
                    .probe_gaps(grid, &camera_grid, &gaps, replay, &mut parts)
                    .await?;
            }
            _ => {
                let all: Vec<(usize, Vec<(usize, usize)>)> = (0..grid.rows)
                    .map(|r| (r, vec![(0, grid.cols.saturating_sub(1))]))
                    .collect();
                parts.gap_cells = grid.ranges_m.iter().filter(|v| v.is_none()).count();
                grid = self.lrf_rows(grid, &all, replay, &mut parts).await?;
            }
        }
        parts.lrf_time_s += (Instant::now() - t_lrf).as_secs_f64();
        parts.lrf_cells = grid
            .ranges_m
            .iter()
            .flatten()
            .count()
            .saturating_sub(lrf_cells_before);
        parts.source = match (parts.frames > 0, parts.lrf_rows > 0) {
            (true, true) => "camera+lrf",
            (true, false) => "camera",
            _ => "lrf",
        }
        .to_string();
        self.depth_time_s += (Instant::now() - t_all).as_secs_f64();
        tracing::info!(
            source = parts.source,
            camera_s = parts.camera_time_s,
            lrf_s = parts.lrf_time_s,
            poses = parts.poses,
            lrf_rows = parts.lrf_rows,
            camera_cells = parts.camera_cells,
            lrf_cells = parts.lrf_cells,
            "depth map made"
        );
        self.journal(&Record::DepthParts {
            parts: parts.clone(),
        })?;
        self.depth_parts = Some(parts);
        self.journal(&Record::DepthDone {
            time_s: self.depth_time_s,
        })?;
        Ok(grid)
    }

    /// Camera frames over the window: the first at its centre (which tells the field of
    /// view), then at the poses that cover it; every frame at a settled, pose-tagged pose,
    /// fused into `self.grid` and `camera_grid`. Returns whether any frame was fused.
    async fn camera_scan(
        &mut self,
        cam: &dyn DepthCamera,
        replay: &Replay,
        camera_grid: &mut DepthGrid,
        parts: &mut DepthParts,
    ) -> Result<bool, Stop> {
        let w = self.spec.window;
        let l = *self.motion.limits();
        let clamp = |p: [f64; 2]| {
            [
                p[0].clamp(l.pan_deg[0], l.pan_deg[1]),
                p[1].clamp(l.tilt_deg[0], l.tilt_deg[1]),
            ]
        };
        let centre = clamp([
            (w.pan_deg[0] + w.pan_deg[1]) / 2.0,
            (w.tilt_deg[0] + w.tilt_deg[1]) / 2.0,
        ]);
        let mut fov = replay.camera_fov_deg;
        let mut any = !replay.depth_frames.is_empty();
        if !replay.depth_frames.contains(&0) {
            if let Some(f) = self.camera_pose(cam, 0, centre, camera_grid, parts).await? {
                fov = Some(f);
                any = true;
            }
        }
        let Some(fov) = fov else {
            self.note_fault("depth camera: no frame at the window centre".into())?;
            return Ok(any);
        };
        let cfg = self.inner.cfg.depth_camera;
        let poses = camera_poses(w.pan_deg, w.tilt_deg, (fov[0], fov[1]), cfg.overlap_deg);
        if poses.len() > 1 {
            for (k, p) in poses.into_iter().enumerate() {
                let k = k + 1;
                if replay.depth_frames.contains(&k) {
                    continue;
                }
                if self
                    .camera_pose(cam, k, clamp(p), camera_grid, parts)
                    .await?
                    .is_some()
                {
                    any = true;
                }
            }
        }
        Ok(any)
    }

    /// Flies to `pose` through the motion gate, lets it settle, grabs the configured frames
    /// (each tagged with the PTU pose at its exposure), fuses them and journals the cells.
    /// Returns the camera's field of view, or `None` when no frame was had there.
    async fn camera_pose(
        &mut self,
        cam: &dyn DepthCamera,
        index: usize,
        pose: [f64; 2],
        camera_grid: &mut DepthGrid,
        parts: &mut DepthParts,
    ) -> Result<Option<[f64; 2]>, Stop> {
        let cfg = self.inner.cfg.depth_camera;
        let mut attempts = 0;
        loop {
            self.checkpoint(HeadState::DepthScan, Some(Phase::Depth))
                .await?;
            match self.fly(Segment::Slew { to: pose }, Phase::Depth).await {
                Ok(()) => break,
                Err(Interrupt::Seg(SegError::Route(e))) => {
                    self.note_fault(format!("depth camera pose {index} unreachable ({e})"))?;
                    return Ok(None);
                }
                Err(_) if attempts < 5 => {
                    attempts += 1;
                    let _ = self.motion.stop().await;
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
                Err(_) => {
                    self.note_fault(format!("depth camera pose {index} not reached"))?;
                    return Ok(None);
                }
            }
        }
        parts.poses += 1;
        tokio::time::sleep(Duration::from_millis(cfg.settle_ms)).await;
        let mut points = Vec::new();
        let mut fov = None;
        let mut failures = 0;
        let mut got = 0;
        let mut last_error = None;
        while got < cfg.frames_per_pose && failures < 3 {
            match cam.grab().await {
                Ok(frame) => {
                    let at = self
                        .motion
                        .pose_at(frame.taken)
                        .or_else(|| self.motion.pose())
                        .unwrap_or(pose);
                    if dist(at, pose) > 0.3 {
                        // The head moved during the exposure: the frame's pose is unsure.
                        tracing::warn!(?at, ?pose, "depth frame taken away from its pose; dropped");
                        failures += 1;
                        continue;
                    }
                    let (h, v) = frame.fov_deg();
                    fov = Some([h, v]);
                    points.extend(frame.head_points(at));
                    got += 1;
                }
                Err(e) => {
                    tracing::warn!(error = %e, camera = cam.describe(), "depth frame failed");
                    last_error = Some(e.to_string());
                    failures += 1;
                }
            }
        }
        parts.frames += got;
        if got == 0 {
            // A faulted or silent camera is "no frame" here: in `auto` the LRF ranges what
            // this pose would have covered (its cells stay gaps of the camera).
            let why = last_error.map_or_else(String::new, |e| format!(" ({e})"));
            let then = match self.inner.cfg.depth_source {
                DepthSource::Auto => "; LRF rows range its part of the window",
                _ => "",
            };
            self.note_fault(format!("depth camera: no frame at pose {index}{why}{then}"))?;
            return Ok(None);
        }
        let Some(grid) = self.grid.as_mut() else {
            return Err(Stop::Fail("depth grid lost".into()));
        };
        let cells: Vec<(usize, usize, f64)> = cells_from_points(grid, &points, cfg.min_points)
            .into_iter()
            .filter(|&(c, r, _)| grid.get(c, r).is_none())
            .collect();
        for &(c, r, v) in &cells {
            grid.set(c, r, Some(v));
            camera_grid.set(c, r, Some(v));
        }
        self.journal(&Record::DepthFrame {
            pose: index,
            fov_deg: fov.unwrap_or([0.0, 0.0]),
            frames: got,
            cells,
        })?;
        Ok(fov)
    }

    /// LRF rows over the camera's gaps, coarse to fine: every `gap_probe_every`-th gap row
    /// (and the last) first; a row between probes only when a probe row within that many
    /// rows found a surface in its gaps, or none is that near (a gap with nothing at all,
    /// such as an open window, costs its probe rows only).
    async fn probe_gaps(
        &mut self,
        grid: DepthGrid,
        camera_grid: &DepthGrid,
        gaps: &[(usize, Vec<(usize, usize)>)],
        replay: &Replay,
        parts: &mut DepthParts,
    ) -> Result<DepthGrid, Stop> {
        let every = self.inner.cfg.depth_camera.gap_probe_every.max(1);
        let probes: Vec<(usize, Vec<(usize, usize)>)> = gaps
            .iter()
            .enumerate()
            .filter(|(k, _)| k % every == 0 || k + 1 == gaps.len())
            .map(|(_, g)| g.clone())
            .collect();
        let grid = self.lrf_rows(grid, &probes, replay, parts).await?;
        // A probe found a surface when the LRF ranged a quarter of its gap cells: a few
        // cells at the rim of an opening (grazing pixels the camera dropped) do not make
        // the rows around it worth a sweep each.
        let found: Vec<usize> = probes
            .iter()
            .filter(|(r, spans)| {
                let (mut gaps, mut filled) = (0usize, 0usize);
                for &(a, b) in spans {
                    // The padding cells have camera ranges: count the gap cells only.
                    for c in (a..=b).filter(|&c| camera_grid.get(c, *r).is_none()) {
                        gaps += 1;
                        filled += usize::from(grid.get(c, *r).is_some());
                    }
                }
                gaps > 0 && 4 * filled >= gaps
            })
            .map(|(r, _)| *r)
            .collect();
        let rest: Vec<(usize, Vec<(usize, usize)>)> = gaps
            .iter()
            .filter(|(r, _)| !probes.iter().any(|(p, _)| p == r))
            .filter(|(r, _)| {
                let near = |p: usize| p.abs_diff(*r) <= every;
                found.iter().any(|&p| near(p)) || !probes.iter().any(|(p, _)| near(*p))
            })
            .cloned()
            .collect();
        self.lrf_rows(grid, &rest, replay, parts).await
    }

    /// Sweeps the LRF over `rows` (row index and column spans), boustrophedon, each sweep
    /// queued on the PTU behind the one before (blended turns); rows a replay finished are
    /// skipped. Each row's filled cells are journaled when its last span is
    /// flown.
    async fn lrf_rows(
        &mut self,
        grid: DepthGrid,
        rows: &[(usize, Vec<(usize, usize)>)],
        replay: &Replay,
        parts: &mut DepthParts,
    ) -> Result<DepthGrid, Stop> {
        let step = grid.step_deg;
        let l = self.motion.limits();
        // One LRF reading per cell along a row: step × rate, with a margin for jitter.
        let v = (step * self.inner.cfg.lrf_rate_hz * 0.8).min(l.max_vel_deg_s * 0.9);
        let mut sweeps = Vec::new();
        let mut flown_rows = 0;
        for (r, spans) in rows {
            let r = *r;
            if replay.depth_rows.contains(&r) || spans.is_empty() {
                continue;
            }
            let forward = flown_rows % 2 == 0;
            flown_rows += 1;
            let mut row: Vec<Segment> = spans
                .iter()
                .map(|&(a, b)| {
                    let (p0, t) = grid.angles(a, r);
                    let (p1, _) = grid.angles(b, r);
                    let (from, to) = if forward { (p0, p1) } else { (p1, p0) };
                    Segment::Sweep {
                        from: [from, t],
                        to: [to, t],
                        velocity_deg_s: v,
                        risk: Risk::Medium,
                        region: r,
                    }
                })
                .collect();
            if !forward {
                row.reverse();
            }
            sweeps.extend(row);
        }
        parts.lrf_rows += flown_rows;
        if sweeps.is_empty() {
            return Ok(grid);
        }
        let start = self.motion.pose().unwrap_or([0.0, 0.0]);
        let segs = self
            .motion
            .secure(&sweeps, start)
            .map_err(|e| Stop::Fail(format!("depth scan cannot be made safe: {e}")))?;
        self.grid = Some(grid);
        let mut segs = segs;
        let mut i = 0;
        while i < segs.len() {
            self.checkpoint(HeadState::DepthScan, Some(Phase::Depth))
                .await?;
            // The next row is queued on the PTU behind this one, as in the gas scan: the
            // head turns into it without stopping.
            self.lookahead = super::fly::chained_after(&segs, i);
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
                    self.progress(HeadState::DepthScan, i + 1, segs.len());
                    i += 1;
                }
                Err(int) => {
                    if self.recover(&mut segs, i, int).await? {
                        i += 1;
                    }
                }
            }
        }
        self.grid
            .take()
            .ok_or_else(|| Stop::Fail("depth grid lost".into()))
    }

    /// Flies the plan from the first segment not yet done, splicing in refinements and the
    /// remainders of interrupted sweeps.
    pub(super) async fn gas_scan(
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
            self.lookahead = super::fly::chained_after(&segs, i);
            match self.fly(segs[i], Phase::Gas).await {
                Ok(()) => {
                    self.flush()?;
                    self.journal(&Record::SegmentDone { index: i })?;
                    self.journal(&Record::ScanTime {
                        time_s: self.scan_time(),
                    })?;
                    self.segments_done = i + 1;
                    self.progress(HeadState::GasScan, i + 1, segs.len());
                    i += 1;
                }
                Err(Interrupt::Refine(new)) => {
                    let _ = self.motion.stop().await;
                    self.flush()?;
                    let here = self.last_sample_pose.unwrap_or([0.0, 0.0]);
                    let mut insert = match self.motion.secure(&new, here) {
                        Ok(safe) => safe,
                        Err(e) => {
                            self.drop_work(format!("refinement at segment {i} not flown ({e})"))?;
                            Vec::new()
                        }
                    };
                    if let Some(rest) = self.remainder(segs[i]) {
                        insert.extend(self.secure_piece(rest, i)?);
                    }
                    tracing::info!(inserted = insert.len(), "refinement inserted");
                    self.splice(&mut segs, i, 1, insert)?;
                }
                Err(Interrupt::Bounded) => {
                    // The fine raster has bounded its source: its remaining lines (and the
                    // slews between them) go, the slew back to the interrupted line stays.
                    let _ = self.motion.stop().await;
                    self.flush()?;
                    let rid = self.refiner.as_ref().map(|r| r.region());
                    let fine = |s: &Segment| matches!(s, Segment::Sweep { region, risk: Risk::High, .. } if Some(*region) == rid);
                    if !fine(&segs[i]) {
                        // Not a fine raster's line after all: fly it again.
                        continue;
                    }
                    let mut end = i;
                    for (j, s) in segs.iter().enumerate().skip(i) {
                        if fine(s) {
                            end = j;
                        } else if !matches!(s, Segment::Slew { .. }) {
                            break;
                        }
                    }
                    tracing::info!(skipped = end + 1 - i, "fine raster bounded its source");
                    self.splice(&mut segs, i, end + 1 - i, Vec::new())?;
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
        tracing::info!(
            readings = self.readings.len(),
            in_turns = self.turn_readings,
            "gas scan flown"
        );
        Ok(())
    }

    /// The gas scan's duration: first motion to last reading.
    pub(super) fn scan_time(&self) -> f64 {
        self.readings
            .last()
            .map(|r| r.time_s)
            .unwrap_or(0.0)
            .max(self.scan_base_s)
    }

    /// Replaces `remove` segments at `at` by `insert`, journaled first so a resume replays
    /// it.
    fn splice(
        &mut self,
        segs: &mut Vec<Segment>,
        at: usize,
        remove: usize,
        insert: Vec<Segment>,
    ) -> Result<(), Stop> {
        let refined = std::mem::take(&mut self.pending_refined);
        let end = at.saturating_add(remove).min(segs.len());
        self.journal(&Record::Splice {
            at,
            remove: end - at,
            insert: insert.clone(),
            refined,
        })?;
        segs.splice(at..end, insert);
        Ok(())
    }

    /// The remainder `rest` of segment `i` made safe under the limits and keep-outs in
    /// force: a sweep is secured from its own ramp-in (so no slew is added), a slew is
    /// routed when it is flown. Sweep length lost is dropped work.
    fn secure_piece(&mut self, rest: Segment, i: usize) -> Result<Vec<Segment>, Stop> {
        let Segment::Sweep {
            from,
            to,
            velocity_deg_s,
            ..
        } = rest
        else {
            return Ok(vec![rest]);
        };
        let l = *self.motion.limits();
        let v = velocity_deg_s.min(l.max_vel_deg_s);
        let (ramp_in, _) = path::ramp_points(from, to, v, &l);
        let safe = match self.motion.secure(&[rest], ramp_in) {
            Ok(s) => s,
            Err(e) => {
                self.drop_work(format!("remainder of segment {i} not flown ({e})"))?;
                return Ok(Vec::new());
            }
        };
        let lost = dist(from, to) - super::sweep_len(&safe);
        if lost > 0.05 {
            self.drop_work(format!(
                "{lost:.1} deg of the remainder of segment {i} outside the limits or in keep-outs"
            ))?;
        }
        Ok(safe)
    }

    /// What is left of a sweep after an interruption: from the last good sample's pose
    /// (backed off a little for overlap) to its end. `None` when nothing is left. It is
    /// made safe again by [`Job::secure_piece`] before it is spliced in.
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
    pub(super) async fn recover(
        &mut self,
        segs: &mut Vec<Segment>,
        i: usize,
        int: Interrupt,
    ) -> Result<bool, Stop> {
        let _ = self.motion.stop().await;
        self.flush()?;
        let seg = segs[i];
        match int {
            Interrupt::Pause
            | Interrupt::Seg(SegError::Ptu(PtuError::Timeout | PtuError::Disconnected))
            | Interrupt::Seg(SegError::NotThere | SegError::NoTelemetry) => {
                match self.remainder(seg) {
                    Some(rest) if rest != seg => {
                        let pieces = self.secure_piece(rest, i)?;
                        let empty = pieces.is_empty();
                        self.splice(segs, i, 1, pieces)?;
                        if empty {
                            // Nothing of it is left to fly: the next segment is at `i` now.
                            return Ok(false);
                        }
                    }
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
                    N::NoSession => {
                        // The firmware has no controller session open: its watchdog closed
                        // the last one (a link loss, a restart: the killed daemon's) and no
                        // heartbeat of ours has opened one yet (the driver's one retry
                        // behind a heartbeat can lose that heartbeat on a lossy link). Ours
                        // come every 50 ms: wait for one, then give the segment up as for
                        // any refusal.
                        let now = Instant::now();
                        let first = match self.no_session {
                            Some((first, last)) if now - last < Duration::from_secs(1) => first,
                            _ => now,
                        };
                        if now - first < NO_SESSION_WAIT {
                            self.no_session = Some((first, now));
                            tokio::time::sleep(Duration::from_millis(100)).await;
                            return Ok(false);
                        }
                        self.no_session = None;
                        self.drop_work(format!(
                            "segment {i} refused by the PTU (NoSession for {:.1} s: no \
                             controller session opened); skipped",
                            (now - first).as_secs_f64()
                        ))?;
                        Ok(true)
                    }
                    N::FaultActive => {
                        // The monitor latches Fault; checkpoint waits for ClearEStop + Resume.
                        tokio::time::sleep(Duration::from_millis(100)).await;
                        Ok(false)
                    }
                    other => {
                        self.drop_work(format!(
                            "segment {i} refused by the PTU ({other:?}); skipped"
                        ))?;
                        Ok(true)
                    }
                }
            }
            Interrupt::Seg(SegError::Ptu(PtuError::DriverGone)) => {
                Err(Stop::Fail("PTU driver stopped".into()))
            }
            Interrupt::Seg(SegError::Route(e)) => {
                self.drop_work(format!("segment {i} unreachable ({e}); skipped"))?;
                Ok(true)
            }
            Interrupt::Refine(_) | Interrupt::Bounded => Ok(false),
        }
    }
}

/// The cells without a range, per row: `(row, [(first col, last col)])`, spans closer than
/// three cells merged (one sweep is cheaper than a stop and a restart) and padded by a cell
/// on each side so the LRF samples the span's edges at speed.
pub(super) fn gap_spans(grid: &DepthGrid) -> Vec<(usize, Vec<(usize, usize)>)> {
    let mut out = Vec::new();
    for r in 0..grid.rows {
        let mut spans: Vec<(usize, usize)> = Vec::new();
        for c in 0..grid.cols {
            if grid.get(c, r).is_some() {
                continue;
            }
            match spans.last_mut() {
                Some(last) if c <= last.1 + 3 => last.1 = c,
                _ => spans.push((c, c)),
            }
        }
        if spans.is_empty() {
            continue;
        }
        let last = grid.cols.saturating_sub(1);
        let mut padded: Vec<(usize, usize)> = Vec::new();
        for (a, b) in spans {
            let (a, b) = (a.saturating_sub(1), (b + 1).min(last));
            match padded.last_mut() {
                Some(p) if a <= p.1 => p.1 = b,
                _ => padded.push((a, b)),
            }
        }
        out.push((r, padded));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use apache_analysis::planning::Window;

    #[test]
    fn gaps_merge_and_pad() {
        let w = Window {
            pan_deg: [0.0, 19.0],
            tilt_deg: [0.0, 2.0],
        };
        let mut g = DepthGrid::for_window(&w, 1.0);
        for r in 0..g.rows {
            for c in 0..g.cols {
                g.set(c, r, Some(3.0));
            }
        }
        // Row 1: holes at 5, 7 (merged) and 15; row 2: a hole at the last column.
        for c in [5, 7, 15] {
            g.set(c, 1, None);
        }
        g.set(19, 2, None);
        assert_eq!(
            gap_spans(&g),
            vec![(1, vec![(4, 8), (14, 16)]), (2, vec![(18, 19)])]
        );
    }
}
