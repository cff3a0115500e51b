//! Request validation: an inspection or confirm request becomes a [`JobSpec`] (window,
//! depth step, planner settings with the request's overrides) or a refusal. Nothing here
//! moves the head or touches the journal.

use apache_analysis::planning::{LevelParams, Window};
use apache_protocol::planner::{self as pl, NackCode};
use apache_protocol::ptu::PanTilt;
use apache_protocol::units::{mdeg_to_deg, umdeg_to_deg};

use super::{refuse, Refusal};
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
        if !(0.01..=45.0).contains(&spacing) {
            return Err(refuse(
                NackCode::InvalidArgument,
                "line spacing must be 0.01..45 deg",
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

    pub(super) fn inspection_spec(&self, r: &pl::InspectionRequest) -> Result<JobSpec, Refusal> {
        self.check_job_id(r.job_id)?;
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
        })
    }

    pub(super) fn confirm_spec(&self, r: &pl::ConfirmRequest) -> Result<JobSpec, Refusal> {
        self.check_job_id(r.job_id)?;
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
        Ok(JobSpec {
            job_id: r.job_id,
            kind: JobKind::Confirm { center: c },
            window,
            depth_step_deg: self.cfg.depth_resolution_deg,
            planner,
        })
    }
}
