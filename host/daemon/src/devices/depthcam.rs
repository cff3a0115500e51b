//! The depth camera: a [`DepthCamera`] trait (grab one frame: time stamp, intrinsics, depths
//! and where the camera sits on the head), the driver that speaks
//! [`apache_protocol::depthcam`] over any [`Connector`] (a serial/USB bridge, a pty of the
//! simulator, an in-memory stream), and the pure geometry that turns a frame taken at a PTU
//! pose into head-frame points and pan/tilt grid cells.
//!
//! A frame whose status carries a fault bit, and a camera that does not answer within the
//! timeout, are errors of [`DepthCamera::grab`], never a frame: the depth scan then leaves
//! that pose's cells to the LRF (`depth_source = "auto"`) and says so in the job's faults.
//!
//! The camera is on the tilt stage, beside the beams: its optical axis is parallel to the
//! LRF/RMLD beam and its optical centre is [`CameraMount::offset_m`] from the axes'
//! intersection (the head-frame origin). Pixels are reprojected through that offset and the
//! PTU pose into the head frame, so the ranges binned into the grid are ranges from the
//! head origin, as the LRF measures them (the parallax of the offset is removed, not
//! ignored).

use std::future::Future;
use std::pin::Pin;
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// The fusion of frames onto the pan/tilt grid and the poses that cover a window: pure
/// geometry, in the planner crate so simulators and benches fuse frames as the daemon does.
pub use apache_analysis::planning::cloud::{
    camera_poses, cells_from_points, fuse_points, FusedCell,
};
use apache_protocol::depthcam::{
    depth_at, parse_frame, DepthWireError, FrameHeader, GrabRequest, FRAME_MAGIC, HEADER_LEN,
};
use serde::{Deserialize, Serialize};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::sync::Mutex;
use tokio::time::Instant;

use super::{BoxStream, Connector};

/// Where the camera sits on the head: on the tilt stage, optical axis along the beam.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraMount {
    /// Optical centre from the axes' intersection in the tilt stage's frame: `[forward along
    /// the beam, left, up]`, m.
    pub offset_m: [f64; 3],
}

impl Default for CameraMount {
    fn default() -> Self {
        // The simulated head's camera (hil-sim `DepthCamConfig::mount_m`).
        Self {
            offset_m: [0.05, 0.09, 0.06],
        }
    }
}

/// Pinhole intrinsics of a depth image, pixels (optical frame: x right, y down, z forward).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    /// Focal length along x.
    pub fx: f64,
    /// Focal length along y.
    pub fy: f64,
    /// Principal point x.
    pub cx: f64,
    /// Principal point y.
    pub cy: f64,
}

/// One depth frame.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthFrame {
    /// Mid-exposure, on the daemon's clock (arrival minus the configured latency).
    pub taken: Instant,
    /// The camera's frame counter.
    pub seq: u32,
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
    /// The intrinsics.
    pub intrinsics: Intrinsics,
    /// The camera's pose on the head.
    pub mount: CameraMount,
    /// Depth along the optical axis per pixel, row-major, m; `None` = no return.
    pub depth_m: Vec<Option<f32>>,
}

impl DepthFrame {
    /// The fields of view `(horizontal, vertical)`, degrees.
    pub fn fov_deg(&self) -> (f64, f64) {
        let k = self.intrinsics;
        (
            2.0 * (self.width as f64 / 2.0 / k.fx).atan().to_degrees(),
            2.0 * (self.height as f64 / 2.0 / k.fy).atan().to_degrees(),
        )
    }

    /// Head-frame points (m) of every pixel with a return, the PTU at `pose` (pan, tilt,
    /// degrees). The head frame is x forward at pan = tilt = 0, y left, z up, origin at the
    /// axes' intersection (the convention of `apache_analysis::planning::direction`).
    pub fn head_points(&self, pose: [f64; 2]) -> Vec<[f64; 3]> {
        let (sp, cp) = pose[0].to_radians().sin_cos();
        let (st, ct) = pose[1].to_radians().sin_cos();
        let f = [ct * cp, ct * sp, st];
        let l = [-sp, cp, 0.0];
        let u = [-st * cp, -st * sp, ct];
        let m = self.mount.offset_m;
        let k = self.intrinsics;
        let at = |a: f64, b: f64, c: f64| {
            [
                f[0] * a + l[0] * b + u[0] * c,
                f[1] * a + l[1] * b + u[1] * c,
                f[2] * a + l[2] * b + u[2] * c,
            ]
        };
        let mut out = Vec::new();
        for (i, d) in self.depth_m.iter().enumerate() {
            let Some(z) = d.map(f64::from).filter(|z| z.is_finite() && *z > 0.0) else {
                continue;
            };
            let (x, y) = ((i % self.width) as f64, (i / self.width) as f64);
            // Pixel centres; optical x right = -left, y down = -up, z = forward.
            let xr = (x + 0.5 - k.cx) / k.fx * z;
            let yd = (y + 0.5 - k.cy) / k.fy * z;
            out.push(at(z + m[0], -xr + m[1], -yd + m[2]));
        }
        out
    }
}

/// Why a frame could not be had.
#[derive(Debug, thiserror::Error)]
pub enum DepthCamError {
    /// The camera's port could not be opened or broke.
    #[error("depth camera link: {0}")]
    Link(#[from] std::io::Error),
    /// No complete frame within the timeout.
    #[error("no depth frame within {0:?}")]
    Timeout(Duration),
    /// The camera sent a frame that does not decode.
    #[error("bad depth frame: {0}")]
    Wire(DepthWireError),
    /// The camera answered with fault bits set: its depths are not measurements.
    #[error("the depth camera reports a fault (status 0x{0:02x})")]
    Fault(u8),
}

/// The future of a [`DepthCamera::grab`].
pub type GrabFuture<'a> =
    Pin<Box<dyn Future<Output = Result<DepthFrame, DepthCamError>> + Send + 'a>>;

/// A depth camera as the job uses it.
pub trait DepthCamera: Send + Sync {
    /// Exposes the next frame and returns it.
    fn grab(&self) -> GrabFuture<'_>;
    /// A name for logs.
    fn describe(&self) -> String;
}

/// Settings of the camera driver.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthCamDriverConfig {
    /// Longest wait for a frame, request to last byte.
    pub timeout: Duration,
    /// Exposure to arrival, subtracted from the arrival time.
    pub latency: Duration,
    /// Where the camera sits on the head.
    pub mount: CameraMount,
}

/// The driver of a camera speaking [`apache_protocol::depthcam`] over a byte stream, which
/// it opens on first use and reopens after a failure.
pub struct StreamDepthCamera {
    connector: Arc<dyn Connector>,
    cfg: DepthCamDriverConfig,
    port: Mutex<Port>,
    next_id: AtomicU32,
}

#[derive(Default)]
struct Port {
    stream: Option<BoxStream>,
    buf: Vec<u8>,
}

impl StreamDepthCamera {
    /// A driver on `connector`.
    pub fn new(connector: Arc<dyn Connector>, cfg: DepthCamDriverConfig) -> Self {
        Self {
            connector,
            cfg,
            port: Mutex::new(Port::default()),
            next_id: AtomicU32::new(1),
        }
    }

    async fn grab_inner(&self) -> Result<DepthFrame, DepthCamError> {
        let mut port = self.port.lock().await;
        if port.stream.is_none() {
            port.stream = Some(self.connector.open().await?);
            port.buf.clear();
        }
        let id = self.next_id.fetch_add(1, Ordering::Relaxed);
        let Port { stream, buf } = &mut *port;
        let Some(s) = stream.as_mut() else {
            return Err(DepthCamError::Link(std::io::ErrorKind::NotConnected.into()));
        };
        s.write_all(&GrabRequest { id }.emit()).await?;
        s.flush().await?;
        let mut chunk = vec![0u8; 64 * 1024];
        loop {
            // Resynchronise at a frame magic; decode what is complete.
            match buf.windows(4).position(|w| w == FRAME_MAGIC) {
                Some(start) => {
                    buf.drain(..start);
                }
                None => {
                    let keep = buf.len().min(3);
                    buf.drain(..buf.len() - keep);
                }
            }
            if buf.len() >= HEADER_LEN {
                match FrameHeader::parse(buf) {
                    Ok(h) if buf.len() >= h.frame_len() => {
                        let len = h.frame_len();
                        match parse_frame(buf) {
                            Ok((h, raw)) if h.request_id == id => {
                                if !h.status.usable() {
                                    buf.drain(..len);
                                    return Err(DepthCamError::Fault(h.status.0));
                                }
                                let frame = self.frame(&h, raw);
                                buf.drain(..len);
                                return Ok(frame);
                            }
                            // A frame for an earlier, timed-out request: stale.
                            Ok(_) => {
                                buf.drain(..len);
                                continue;
                            }
                            Err(e) => {
                                tracing::debug!(error = %e, "depthcam: frame dropped");
                                buf.drain(..1);
                                continue;
                            }
                        }
                    }
                    Ok(_) => {}
                    Err(e) => {
                        tracing::debug!(error = %e, "depthcam: bad header");
                        buf.drain(..1);
                        continue;
                    }
                }
            }
            let n = s.read(&mut chunk).await?;
            if n == 0 {
                return Err(DepthCamError::Link(
                    std::io::ErrorKind::UnexpectedEof.into(),
                ));
            }
            buf.extend_from_slice(&chunk[..n]);
        }
    }

    fn frame(&self, h: &FrameHeader, raw: &[u8]) -> DepthFrame {
        let now = Instant::now();
        let i = h.intrinsics;
        DepthFrame {
            taken: now.checked_sub(self.cfg.latency).unwrap_or(now),
            seq: h.seq,
            width: usize::from(h.width),
            height: usize::from(h.height),
            intrinsics: Intrinsics {
                fx: f64::from(i.fx),
                fy: f64::from(i.fy),
                cx: f64::from(i.cx),
                cy: f64::from(i.cy),
            },
            mount: self.cfg.mount,
            depth_m: (0..h.pixels())
                .map(|k| {
                    depth_at(raw, k)
                        .filter(|&mm| mm > 0)
                        .map(|mm| f32::from(mm) / 1000.0)
                })
                .collect(),
        }
    }
}

impl DepthCamera for StreamDepthCamera {
    fn grab(&self) -> GrabFuture<'_> {
        Box::pin(async move {
            match tokio::time::timeout(self.cfg.timeout, self.grab_inner()).await {
                Ok(Ok(f)) => Ok(f),
                Ok(Err(e)) => {
                    if matches!(e, DepthCamError::Link(_)) {
                        // Reopen on the next grab.
                        let mut port = self.port.lock().await;
                        port.stream = None;
                    }
                    Err(e)
                }
                Err(_) => Err(DepthCamError::Timeout(self.cfg.timeout)),
            }
        })
    }

    fn describe(&self) -> String {
        self.connector.describe()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use apache_analysis::planning::{DepthGrid, Window};

    /// A frame of a flat wall `x_wall` m in front of the head, seen from `mount` at `pose`.
    fn wall_frame(x_wall: f64, mount: [f64; 3], pose: [f64; 2]) -> DepthFrame {
        let (w, h) = (64usize, 48usize);
        let k = Intrinsics {
            fx: 40.0,
            fy: 40.0,
            cx: 32.0,
            cy: 24.0,
        };
        let (sp, cp) = pose[0].to_radians().sin_cos();
        let (st, ct) = pose[1].to_radians().sin_cos();
        let f = [ct * cp, ct * sp, st];
        let l = [-sp, cp, 0.0];
        let u = [-st * cp, -st * sp, ct];
        let o: Vec<f64> = (0..3)
            .map(|i| f[i] * mount[0] + l[i] * mount[1] + u[i] * mount[2])
            .collect();
        let mut depth = Vec::new();
        for y in 0..h {
            for x in 0..w {
                let xr = (x as f64 + 0.5 - k.cx) / k.fx;
                let yd = (y as f64 + 0.5 - k.cy) / k.fy;
                let d: Vec<f64> = (0..3).map(|i| f[i] - l[i] * xr - u[i] * yd).collect();
                // Ray o + s·d meets x = x_wall; z-depth along f is s (d·f = 1).
                let s = (x_wall - o[0]) / d[0];
                depth.push(Some(s as f32));
            }
        }
        DepthFrame {
            taken: Instant::now(),
            seq: 0,
            width: w,
            height: h,
            intrinsics: k,
            mount: CameraMount { offset_m: mount },
            depth_m: depth,
        }
    }

    #[test]
    fn reprojection_removes_the_mount_parallax() {
        let mount = [0.05, 0.3, 0.2];
        let f = wall_frame(2.0, mount, [10.0, -5.0]);
        let pts = f.head_points([10.0, -5.0]);
        assert_eq!(pts.len(), 64 * 48);
        assert!(
            pts.iter().all(|p| (p[0] - 2.0).abs() < 1e-4),
            "{:?}",
            pts[0]
        );
        let w = Window {
            pan_deg: [-10.0, 30.0],
            tilt_deg: [-25.0, 15.0],
        };
        let grid = DepthGrid::for_window(&w, 1.0);
        let cells = cells_from_points(&grid, &pts, 1);
        assert!(cells.len() > 100);
        for (c, r, range) in cells {
            let (p, t) = grid.angles(c, r);
            let d = apache_analysis::planning::direction(p, t);
            // The range from the head origin to the wall along the cell's direction.
            let truth = 2.0 / d[0];
            assert!((range - truth).abs() < 0.03, "{p} {t}: {range} vs {truth}");
        }
        // Ignoring the mount would have put the points 30 cm to the side: the same cells
        // would then be about a degree off at 2 m, which the check above would catch.
        let wrong = DepthFrame {
            mount: CameraMount { offset_m: [0.0; 3] },
            ..f
        };
        let p0 = wrong.head_points([10.0, -5.0]);
        assert!((p0[0][1] - pts[0][1]).abs() > 0.2);
    }

    #[test]
    fn a_wide_camera_covers_fifty_degrees_in_one_pose() {
        let one = camera_poses([-25.0, 25.0], [-25.0, 25.0], (87.0, 58.0), 2.0);
        assert_eq!(one, vec![[0.0, 0.0]]);
        let many = camera_poses([-60.0, 60.0], [-40.0, 40.0], (87.0, 58.0), 2.0);
        assert_eq!(many.len(), 2 * 2);
        // Neighbouring frames overlap and the outer ones reach the window's edges.
        assert!(many.iter().all(|p| p[0].abs() + 43.5 >= 60.0 + 2.0 - 1e-9));
        assert!(many.iter().all(|p| p[1].abs() + 29.0 >= 40.0 + 2.0 - 1e-9));
        assert!(many[0][0] + 43.5 > many[1][0] - 43.5);
    }

    #[test]
    fn robust_mean_drops_a_flying_pixel() {
        let w = Window {
            pan_deg: [0.0, 0.0],
            tilt_deg: [0.0, 0.0],
        };
        let grid = DepthGrid::for_window(&w, 1.0);
        let pts = [
            [4.0, 0.0, 0.0],
            [4.02, 0.0, 0.0],
            [3.0, 0.0, 0.0],
            [4.01, 0.0, 0.0],
            [4.03, 0.0, 0.0],
        ];
        let c = cells_from_points(&grid, &pts, 1);
        assert_eq!(c.len(), 1);
        // The flyer at 3 m is dropped, the rest averaged.
        assert!((c[0].2 - 4.015).abs() < 1e-9, "{c:?}");
        assert!(cells_from_points(&grid, &pts[..1], 2).is_empty());
    }
}
