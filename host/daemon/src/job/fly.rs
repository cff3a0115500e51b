//! Flying one segment through the motion gate while taking the phase's samples: LRF ranges
//! into the depth grid, RMLD sub-readings tagged with the pose they were taken at (and fed
//! to the refiner), beam ranges for jobs without a depth scan.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use apache_analysis::planning::{path, Reading, Risk, Segment};
use tokio::time::Instant;

use super::{Job, Phase, Stop};
use crate::devices::{LrfSample, PtuError, RmldSample, Stamped};
use crate::journal::Record;
use crate::motion::{Motion, MotionError};
use crate::record::Item;
use crate::safety::{dist, SafetyError};

/// LRF samples kept for tagging readings with a range: 320 ms at the default 100 Hz, more
/// than one RMLD period (the span of one sample's sub-readings).
const RECENT_RANGES: usize = 32;

/// Why one segment did not complete.
#[derive(Debug)]
pub(super) enum SegError {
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

impl From<MotionError> for SegError {
    fn from(e: MotionError) -> Self {
        match e {
            MotionError::Ptu(e) => SegError::Ptu(e),
            // Refused by the gate at command time: as unreachable as a failed route.
            MotionError::Unsafe(e) => SegError::Route(e),
        }
    }
}

impl SegError {
    /// A wait for the PTU to arrive that failed: a timeout means it is not there.
    fn arrival(e: PtuError) -> Self {
        match e {
            PtuError::Timeout => SegError::NotThere,
            e => SegError::Ptu(e),
        }
    }
}

/// Why `fly` returned before the segment completed.
pub(super) enum Interrupt {
    Pause,
    Refine(Vec<Segment>),
    /// The fine raster in flight has bounded its source ([`Refiner::take_stop`]): the rest
    /// of it is skipped.
    Bounded,
    Seg(SegError),
}

impl Job {
    /// Flies one segment while collecting the phase's samples.
    pub(super) async fn fly(&mut self, seg: Segment, phase: Phase) -> Result<(), Interrupt> {
        let queued = self.queued.take();
        // The direct slew to a sweep already queued on the PTU is the PTU's to fly (a
        // blended turn, or its stop and approach): a move now would cancel the queue.
        if let (Segment::Slew { to }, Some(q)) = (seg, queued) {
            if ramp_in(&q, self.motion.limits()).is_some_and(|p| dist(p, to) < 1e-6)
                && self.motion.moving()
            {
                self.queued = Some(q);
                return Ok(());
            }
        }
        // Queued and still in flight (a pause or a stop in between cleared the PTU's queue).
        let in_flight = queued == Some(seg) && self.motion.moving();
        let next = self.lookahead.take();
        let sweeping = Arc::new(AtomicBool::new(false));
        self.last_sample_pose = None;
        let flight = fly_motion(
            self.motion.clone(),
            seg,
            sweeping.clone(),
            Chain { in_flight, next },
        );
        tokio::pin!(flight);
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
                r = &mut flight => {
                    return match r {
                        Ok(queued_next) => {
                            self.queued = queued_next;
                            Ok(())
                        }
                        Err(e) => Err(Interrupt::Seg(e)),
                    };
                }
                s = self.rmld_rx.recv(), if phase == Phase::Gas => {
                    let Ok(s) = s else { continue };
                    if !sweeping.load(Ordering::Relaxed) {
                        continue;
                    }
                    let (refine, bounded) = self.on_rmld(&s, risk).map_err(|_| Interrupt::Pause)?;
                    if let Some(refine) = refine {
                        self.record(Item::Plan { segments: refine.clone(), refinement: true });
                        return Err(Interrupt::Refine(refine));
                    }
                    if bounded {
                        return Err(Interrupt::Bounded);
                    }
                }
                s = self.lrf_rx.recv() => {
                    let Ok(s) = s else { continue };
                    if phase == Phase::Gas {
                        self.note_range(&s);
                        self.on_beam_range(&s);
                    } else if sweeping.load(Ordering::Relaxed) {
                        self.on_lrf(&s);
                    }
                }
                _ = tick.tick() => {
                    if let Some(p) = self.motion.pose() {
                        self.record(Item::Pose(p));
                    }
                    if self.maybe_flush().is_err() {
                        return Err(Interrupt::Pause);
                    }
                    if self.pause_reason(Some(phase)).is_some() {
                        // Shown at once: the recovery that follows may wait on a dead link.
                        self.mark_paused();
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
        let Some(p) = self.motion.pose_at(s.taken) else {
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

    /// Keeps the LRF's recent ranges of a gas scan, so each RMLD reading carries the range
    /// of its own instant (the LRF is co-aligned with the RMLD beam).
    fn note_range(&mut self, s: &Stamped<LrfSample>) {
        if self.recent_ranges.len() >= RECENT_RANGES {
            self.recent_ranges.pop_front();
        }
        self.recent_ranges.push_back((s.taken, s.sample.range_m));
    }

    /// The LRF range nearest in time to `t`, if one was taken within an LRF period of it.
    fn range_near(&self, t: Instant) -> Option<f64> {
        let tolerance = self.inner.devices.lrf.config().period() + Duration::from_millis(1);
        let gap = |taken: Instant| {
            taken
                .saturating_duration_since(t)
                .max(t.saturating_duration_since(taken))
        };
        self.recent_ranges
            .iter()
            .min_by_key(|(taken, _)| gap(*taken))
            .filter(|(taken, _)| gap(*taken) <= tolerance)
            .and_then(|(_, r)| *r)
    }

    /// Bins one LRF range taken during a gas scan into `beam_depth` (first range per cell).
    fn on_beam_range(&mut self, s: &Stamped<LrfSample>) {
        let (Some(range), Some(p)) = (s.sample.range_m, self.motion.pose_at(s.taken)) else {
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
    /// segments when the refiner asks for them, and whether the fine raster in flight has
    /// bounded its source.
    fn on_rmld(
        &mut self,
        s: &Stamped<RmldSample>,
        risk: Risk,
    ) -> Result<(Option<Vec<Segment>>, bool), Stop> {
        if !s.sample.valid {
            return Ok((None, false));
        }
        let period = self.inner.devices.rmld.config().period();
        let times = s.sample.sub_times(s.taken, period);
        if self.motion.turning() {
            // Taken in a blended turn between two lines: kept (the beam still sweeps the
            // scene, at the pose telemetry gives) and counted apart.
            self.turn_readings = self.turn_readings.saturating_add(times.len());
        }
        let mut refine = None;
        let mut bounded = false;
        for (t, &v) in times.into_iter().zip(&s.sample.ppm_m) {
            let Some(p) = self.motion.pose_at(t) else {
                continue;
            };
            let time_s =
                self.scan_base_s + t.saturating_duration_since(self.scan_origin).as_secs_f64();
            let r = Reading {
                time_s,
                pan_deg: p[0],
                tilt_deg: p[1],
                ppm_m: v,
                range_m: self.range_near(t),
                rmld_status: s.sample.status,
                reflection_pct: s.sample.reflection,
            };
            let index = self.index_offset.saturating_add(self.readings.len() as u32);
            self.journal
                .append(&Record::Reading { index, reading: r })
                .map_err(|e| Stop::Fail(e.to_string()))?;
            self.readings.push(r);
            self.record(Item::Reading { index, reading: r });
            self.batch_since.get_or_insert_with(Instant::now);
            self.last_sample_pose = Some(p);
            if let Some(rf) = self.refiner.as_mut() {
                let segs = rf.on_reading(&r, risk);
                if !segs.is_empty() {
                    // Journaled with the splice, so a resumed job's refiner knows the place.
                    if let Some(&center_deg) = rf.refined().last() {
                        self.pending_refined.push(crate::journal::Refined {
                            reading: index,
                            center_deg,
                            risk: Some(risk),
                        });
                    }
                    refine.get_or_insert(segs);
                }
                bounded |= rf.take_stop();
            }
        }
        self.maybe_flush()?;
        let bounded = bounded && refine.is_none();
        Ok((refine, bounded))
    }
}

/// Moves to `p` at full speed and waits until the PTU rests there.
async fn move_to(motion: &Motion, p: [f64; 2]) -> Result<(), SegError> {
    let from = motion.pose().ok_or(SegError::NoTelemetry)?;
    let t0 = Instant::now();
    motion.move_to(p, motion.max_vel()).await?;
    let timeout = Duration::from_secs_f64(path::slew_time(from, p, motion.limits()) * 2.0 + 3.0);
    motion
        .wait_at(t0, timeout, p, 0.15)
        .await
        .map_err(SegError::arrival)
}

/// The sweep after segment `i` of `segs` that the PTU can be asked to queue behind it: the
/// next segment when it is a sweep, or the one after a single slew (the slew to its ramp-in
/// the plan's securing adds; `fly` leaves that slew to the PTU only when it goes straight to
/// the queued sweep's ramp-in, a routed detour has several).
pub(super) fn chained_after(segs: &[Segment], i: usize) -> Option<Segment> {
    let Segment::Sweep { .. } = segs.get(i)? else {
        return None;
    };
    match (segs.get(i + 1), segs.get(i + 2)) {
        (Some(s @ Segment::Sweep { .. }), _) => Some(*s),
        (Some(Segment::Slew { .. }), Some(s @ Segment::Sweep { .. })) => Some(*s),
        _ => None,
    }
}

/// Ramp-in point of a sweep segment.
fn ramp_in(seg: &Segment, limits: &apache_analysis::planning::PtuLimits) -> Option<[f64; 2]> {
    match *seg {
        Segment::Sweep {
            from,
            to,
            velocity_deg_s,
            ..
        } => Some(path::ramp_points(from, to, velocity_deg_s.min(limits.max_vel_deg_s), limits).0),
        Segment::Slew { .. } => None,
    }
}

/// How a sweep takes part in a chain of sweeps queued on the PTU.
struct Chain {
    /// It was queued behind the sweep before and the PTU is flying the chain.
    in_flight: bool,
    /// The sweep to queue behind it.
    next: Option<Segment>,
}

/// The PTU motion of one segment (routed around keep-outs); `sweeping` is set while the
/// constant-velocity pass is being flown. A sweep with a successor queues it on the PTU
/// and ends when the head is past its end (the PTU turns into the next line on its own);
/// returns the sweep it queued.
async fn fly_motion(
    motion: Motion,
    seg: Segment,
    sweeping: Arc<AtomicBool>,
    chain: Chain,
) -> Result<Option<Segment>, SegError> {
    let here = || motion.pose().ok_or(SegError::NoTelemetry);
    match seg {
        Segment::Slew { to } => {
            for w in motion.route(here()?, to).map_err(SegError::Route)? {
                move_to(&motion, w).await?;
            }
            Ok(None)
        }
        Segment::Sweep {
            from,
            to,
            velocity_deg_s,
            ..
        } => {
            let l = *motion.limits();
            let v = velocity_deg_s.min(l.max_vel_deg_s);
            let (ramp_in, ramp_out) = path::ramp_points(from, to, v, &l);
            let t0 = Instant::now();
            if !chain.in_flight {
                if dist(here()?, ramp_in) > 0.05 {
                    for w in motion.route(here()?, ramp_in).map_err(SegError::Route)? {
                        move_to(&motion, w).await?;
                    }
                }
                motion.sweep(from, to, v).await?;
            }
            sweeping.store(true, Ordering::Relaxed);
            // The next line goes to the PTU now, while this one flies, so the PTU can blend
            // the two; refused (queue full, unsafe), it is flown on its own after this one.
            let queued = match chain.next {
                Some(
                    n @ Segment::Sweep {
                        from: nf,
                        to: nt,
                        velocity_deg_s: nv,
                        ..
                    },
                ) => match motion.queue_sweep(ramp_out, nf, nt, nv).await {
                    Ok(()) => Some(n),
                    Err(e) => {
                        tracing::debug!(error = %e, "next sweep not queued; flown on its own");
                        None
                    }
                },
                _ => None,
            };
            let t = dist(from, to) / v.max(1e-3) + 2.0 * v / l.max_acc_deg_s2;
            let timeout = Duration::from_secs_f64(t * 1.5 + 3.0);
            let r = if queued.is_some() {
                motion.wait_past(t0, timeout, from, to, 0.02).await
            } else {
                motion.wait_at(t0, timeout, ramp_out, 0.3).await
            };
            sweeping.store(false, Ordering::Relaxed);
            r.map_err(SegError::arrival).map(|()| queued)
        }
    }
}
