//! Request validation: an inspection or confirm request becomes a [`JobSpec`] (window,
//! depth step, planner settings with the request's overrides) or a refusal. Nothing here
//! moves the head or touches the journal.
//!
//! The numbers arrive as wire integers, so NaN cannot reach here; what is checked is their
//! range: a head pose within 10 km and one turn of yaw, rates above zero and within the PTU's limit, spacings at least
//! `min_spacing_deg`, windows non-empty and inside the soft limits, and the estimated time
//! of the job at most `max_job_s` (rasters and confirms from their plan, risk jobs from
//! their depth scan here and from their gas-scan plan once it is made).

use apache_analysis::planning::{self, LevelParams, PtuLimits, Window};
use apache_protocol::planner::{self as pl, NackCode};
use apache_protocol::ptu::PanTilt;
use apache_protocol::units::{mdeg_to_deg, mm_to_m, umdeg_to_deg};

use super::{refuse, Refusal};
use crate::config::HeadGeometry;
use crate::journal::{JobKind, JobSpec};
use crate::state::Inner;

/// A request angle in µ°, where 0 asks for `default` (degrees); the result must lie in
/// `range` or the request is refused with `detail`.
fn angle_param(
    raw: u32,
    default: f64,
    range: std::ops::RangeInclusive<f64>,
    detail: &str,
) -> Result<f64, Refusal> {
    let v = if raw == 0 { default } else { umdeg_to_deg(raw) };
    if range.contains(&v) {
        Ok(v)
    } else {
        Err(refuse(NackCode::InvalidArgument, detail))
    }
}

/// A lower bound of the depth scan's time, seconds: one sweep per grid row at the speed
/// that gives one LRF reading per cell (as the job's depth scan flies it), slews left out.
fn depth_scan_time(w: &Window, step: f64, lrf_rate_hz: f64, l: &PtuLimits) -> f64 {
    let rows = ((w.tilt_deg[1] - w.tilt_deg[0]) / step).floor() + 1.0;
    let v = (step * lrf_rate_hz * 0.8).min(l.max_vel_deg_s * 0.9);
    rows * (w.pan_deg[1] - w.pan_deg[0]) / v
}

/// A request's head pose in the world frame, refused beyond the wire's stated bounds (10 km,
/// one turn of yaw): a corrupted or saturated number must not place the job's leaks.
fn head_geometry(h: &pl::HeadPose) -> Result<HeadGeometry, Refusal> {
    if !h.in_range() {
        return Err(refuse(
            NackCode::InvalidArgument,
            "head pose beyond 10 km or yaw beyond 360 deg",
        ));
    }
    Ok(HeadGeometry {
        position_m: h.position_mm.map(mm_to_m),
        yaw_deg: mdeg_to_deg(h.yaw),
    })
}

/// The request's window in degrees.
fn window_deg(w: &pl::Window) -> Window {
    let (p0, t0) = w.min.to_deg();
    let (p1, t1) = w.max.to_deg();
    Window {
        pan_deg: [p0, p1],
        tilt_deg: [t0, t1],
    }
}

impl Inner {
    fn level(&self, p: &pl::LineParams, default: LevelParams) -> Result<LevelParams, Refusal> {
        let spacing = if p.spacing == 0 {
            default.spacing_deg
        } else {
            umdeg_to_deg(p.spacing)
        };
        let velocity = if p.velocity == 0 {
            default.velocity_deg_s
        } else {
            umdeg_to_deg(p.velocity)
        };
        if !(self.cfg.min_spacing_deg..=45.0).contains(&spacing) {
            return Err(refuse(
                NackCode::InvalidArgument,
                &format!(
                    "line spacing must be {}..45 deg (min_spacing_deg)",
                    self.cfg.min_spacing_deg
                ),
            ));
        }
        if velocity > self.cfg.limits.max_vel_deg_s {
            return Err(refuse(
                NackCode::OutOfLimits,
                "sweep velocity above the PTU's limit",
            ));
        }
        if velocity < 0.01 {
            return Err(refuse(
                NackCode::InvalidArgument,
                "sweep velocity too small",
            ));
        }
        Ok(LevelParams {
            spacing_deg: spacing,
            velocity_deg_s: velocity,
        })
    }

    /// Refuses a job whose estimated time `t` (seconds) is above `max_job_s`.
    fn check_duration(&self, what: &str, t: f64) -> Result<(), Refusal> {
        let cap = self.cfg.max_job_s;
        if t.is_finite() && t <= cap {
            return Ok(());
        }
        Err(refuse(
            NackCode::InvalidArgument,
            &format!(
                "{what} would take {:.1} h, above max_job_s = {:.1} h",
                t / 3600.0,
                cap / 3600.0
            ),
        ))
    }

    /// The estimated time of a raster of `window` with `p`, checked against the cap.
    fn check_raster_time(&self, window: &Window, p: &LevelParams) -> Result<(), Refusal> {
        let plan = planning::plan_raster(window, p, &self.cfg.limits)
            .map_err(|e| refuse(NackCode::InvalidArgument, &format!("cannot plan: {e}")))?;
        self.check_duration("the raster", plan.estimated_time_s)
    }

    fn check_job_id(&self, id: u32) -> Result<(), Refusal> {
        let known = self.st.lock().map(|s| s.jobs.contains(id)).unwrap_or(true);
        if known {
            return Err(refuse(NackCode::InvalidArgument, "job id already used"));
        }
        Ok(())
    }

    fn check_window(&self, w: &Window, step: f64) -> Result<(), Refusal> {
        let ok = |a: [f64; 2]| a[0].is_finite() && a[1].is_finite() && a[0] < a[1];
        if !ok(w.pan_deg) || !ok(w.tilt_deg) {
            return Err(refuse(
                NackCode::InvalidArgument,
                "window must have min < max",
            ));
        }
        if let Err(e) = self.motion.safety().check_window(w) {
            return Err(refuse(NackCode::OutOfLimits, &e.to_string()));
        }
        let cells = ((w.pan_deg[1] - w.pan_deg[0]) / step + 1.0)
            * ((w.tilt_deg[1] - w.tilt_deg[0]) / step + 1.0);
        if cells > 250_000.0 {
            return Err(refuse(
                NackCode::InvalidArgument,
                "window too large for this resolution",
            ));
        }
        Ok(())
    }

    /// The job's spec; `head` is the pose `StartInspectionAt` named (the configuration's
    /// `[head]` without one).
    pub(super) fn inspection_spec(
        &self,
        r: &pl::InspectionRequest,
        head: Option<&pl::HeadPose>,
    ) -> Result<JobSpec, Refusal> {
        self.check_job_id(r.job_id)?;
        let head = match head {
            Some(h) => head_geometry(h)?,
            None => self.cfg.head,
        };
        let mut window = window_deg(&r.window);
        if r.window.min == PanTilt::default() && r.window.max == PanTilt::default() {
            window = self
                .cfg
                .default_window
                .ok_or_else(|| refuse(NackCode::InvalidArgument, "empty window and no default"))?;
        }
        let step = angle_param(
            r.depth_resolution,
            self.cfg.depth_resolution_deg,
            0.05..=10.0,
            "depth resolution must be 0.05..10 deg",
        )?;
        let mut planner = self.cfg.planner.clone();
        planner.rmld_rate_hz = self.cfg.rmld_rate_hz;
        let kind = match &r.strategy {
            pl::Strategy::Raster(p) => {
                let l = self.level(p, self.cfg.raster)?;
                self.check_window(&window, l.spacing_deg.min(step).max(0.05))?;
                self.check_raster_time(&window, &l)?;
                JobKind::Raster {
                    spacing_deg: l.spacing_deg,
                    velocity_deg_s: l.velocity_deg_s,
                }
            }
            pl::Strategy::RiskBased(p) => {
                if let Some(h) = &p.high {
                    planner.high = self.level(h, planner.high)?;
                }
                if let Some(m) = &p.medium {
                    planner.medium = self.level(m, planner.medium)?;
                }
                if let Some(l) = &p.low {
                    planner.low = self.level(l, planner.low)?;
                }
                if let Some(m) = p.margin {
                    let m = umdeg_to_deg(m);
                    if m > 20.0 {
                        return Err(refuse(NackCode::InvalidArgument, "margin above 20 deg"));
                    }
                    planner.margin_deg = m;
                }
                self.check_window(&window, step)?;
                let t = depth_scan_time(&window, step, self.cfg.lrf_rate_hz, &self.cfg.limits);
                self.check_duration("the depth scan", t)?;
                JobKind::Risk {
                    adaptive: p.adaptive,
                }
            }
        };
        Ok(JobSpec {
            job_id: r.job_id,
            kind,
            window,
            depth_step_deg: step,
            planner,
            head: Some(head),
        })
    }

    /// The confirm job's spec; `head` is the pose `StartConfirmAt` named (the configuration's
    /// `[head]` without one), refused like an inspection's before anything moves.
    pub(super) fn confirm_spec(
        &self,
        r: &pl::ConfirmRequest,
        head: Option<&pl::HeadPose>,
    ) -> Result<JobSpec, Refusal> {
        self.check_job_id(r.job_id)?;
        let head = match head {
            Some(h) => head_geometry(h)?,
            None => self.cfg.head,
        };
        let c = [mdeg_to_deg(r.center.pan), mdeg_to_deg(r.center.tilt)];
        if let Err(e) = self.motion.safety().check_point(c) {
            return Err(refuse(NackCode::OutOfLimits, &e.to_string()));
        }
        let rad = angle_param(
            r.radius,
            self.cfg.confirm_radius_deg,
            0.1..=20.0,
            "confirm radius must be 0.1..20 deg",
        )?;
        let l = &self.cfg.limits;
        let window = Window {
            pan_deg: [
                (c[0] - rad).max(l.pan_deg[0]),
                (c[0] + rad).min(l.pan_deg[1]),
            ],
            tilt_deg: [
                (c[1] - rad).max(l.tilt_deg[0]),
                (c[1] + rad).min(l.tilt_deg[1]),
            ],
        };
        self.check_window(&window, 0.1)?;
        let mut planner = self.cfg.planner.clone();
        planner.rmld_rate_hz = self.cfg.rmld_rate_hz;
        if let Some(high) = planner.level(planning::Risk::High) {
            self.check_raster_time(&window, &high)?;
        }
        Ok(JobSpec {
            job_id: r.job_id,
            kind: JobKind::Confirm { center: c },
            window,
            depth_step_deg: self.cfg.depth_resolution_deg,
            planner,
            head: Some(head),
        })
    }
}
