//! The two scans over a list of segments: the depth scan (one LRF sweep per grid row) and
//! the gas scan (the plan, with refinements and remainders spliced in as it goes), and the
//! recovery of a segment that did not complete.

use std::time::Duration;

use apache_analysis::planning::{path, DepthGrid, Risk, RiskPlan, Segment};
use apache_protocol::planner::HeadState;
use tokio::time::Instant;

use super::fly::{Interrupt, SegError};
use super::{Job, Phase, Stop};
use crate::devices::PtuError;
use crate::journal::{Record, Replay};
use crate::safety::dist;

impl Job {
    /// Sweeps the window row by row with the LRF (rows a replay finished are skipped) and
    /// returns the filled depth grid.
    pub(super) async fn depth_scan(&mut self, replay: &Replay) -> Result<DepthGrid, Stop> {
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
        let l = self.motion.limits();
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
        let start = self.motion.pose().unwrap_or([0.0, 0.0]);
        let segs = self
            .motion
            .secure(&rows, start)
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
        self.depth_time_s += (Instant::now() - t0).as_secs_f64();
        self.journal(&Record::DepthDone {
            time_s: self.depth_time_s,
        })?;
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

    /// Replaces segment `at` by `insert`, journaled first so a resume replays it.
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
                        self.splice(segs, i, pieces)?;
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
            Interrupt::Refine(_) => Ok(false),
        }
    }
}
