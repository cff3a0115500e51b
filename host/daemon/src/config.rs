//! Daemon configuration: one TOML file, every key with a default, every key overridable on the
//! command line (`apache-head run --set key.path=value`, plus named flags for the ports).

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::devices::{Devices, DriverSettings, PtuConfig, StreamConnector};
use apache_analysis::planning::{LevelParams, PlannerConfig, PtuLimits, Window};

/// Where the head sits in the world.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HeadGeometry {
    /// Position of the pan/tilt axes' intersection, world frame, m.
    pub position_m: [f64; 3],
    /// World heading of pan = 0, degrees.
    pub yaw_deg: f64,
}

impl Default for HeadGeometry {
    fn default() -> Self {
        Self {
            position_m: [0.0, 0.0, 1.0],
            yaw_deg: 0.0,
        }
    }
}

impl HeadGeometry {
    /// A head-frame point in the world frame (yaw about +z, then the head position).
    pub fn to_world(&self, p: [f64; 3]) -> [f64; 3] {
        let (s, c) = self.yaw_deg.to_radians().sin_cos();
        [
            self.position_m[0] + c * p[0] - s * p[1],
            self.position_m[1] + s * p[0] + c * p[1],
            self.position_m[2] + p[2],
        ]
    }
}

/// Triangulation of a job's leaks with the beams of earlier jobs taken from other head poses.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TriangulationConfig {
    /// Look for earlier jobs' leaks at all.
    pub enabled: bool,
    /// Smallest distance between two head positions for their views to be combined, m.
    pub min_baseline_m: f64,
    /// Smallest angle between two beams at one source, degrees (the depth along near-parallel
    /// beams is not observable).
    pub min_angle_deg: f64,
    /// Size of a plume, m: beams passing further apart look at different sources.
    pub max_miss_m: f64,
    /// Floor of a leak's angular uncertainty, degrees (a leak of one reading states none).
    pub min_uncertainty_deg: f64,
}

impl Default for TriangulationConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            min_baseline_m: 0.5,
            min_angle_deg: 3.0,
            max_miss_m: 0.3,
            min_uncertainty_deg: 0.05,
        }
    }
}

/// A pan/tilt box the beams must never enter (people, windows, ...).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeepOut {
    /// Pan interval `[min, max]`, degrees.
    pub pan_deg: [f64; 2],
    /// Tilt interval `[min, max]`, degrees.
    pub tilt_deg: [f64; 2],
}

/// Ports of the devices and the planner link (the `run` command's defaults).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PortsConfig {
    /// PTU serial port path (exclusive with `ptu_can`).
    pub ptu_serial: Option<String>,
    /// PTU CAN interface (`can0`).
    pub ptu_can: Option<String>,
    /// PTU node id on CAN.
    pub ptu_can_node: u8,
    /// RMLD serial port path.
    pub rmld_serial: Option<String>,
    /// LRF serial port path.
    pub lrf_serial: Option<String>,
    /// Depth camera port path (a simulator pty or a camera bridge); none: no camera.
    pub depthcam_serial: Option<String>,
    /// Planner serial port path, or `pty` to create a pseudo-terminal.
    pub planner_serial: Option<String>,
    /// Optional loopback TCP address for a development planner link.
    pub planner_tcp: Option<String>,
    /// Baud rate of the PTU port.
    pub ptu_baud: u32,
    /// Baud rate of the RMLD port.
    pub rmld_baud: u32,
    /// Baud rate of the LRF port.
    pub lrf_baud: u32,
    /// Baud rate of the depth camera port (a pty ignores it).
    pub depthcam_baud: u32,
    /// Baud rate of the planner port.
    pub planner_baud: u32,
}

impl Default for PortsConfig {
    fn default() -> Self {
        Self {
            ptu_serial: None,
            ptu_can: None,
            ptu_can_node: 1,
            rmld_serial: None,
            lrf_serial: None,
            depthcam_serial: None,
            planner_serial: None,
            planner_tcp: None,
            ptu_baud: 115_200,
            rmld_baud: 115_200,
            lrf_baud: 115_200,
            depthcam_baud: 921_600,
            planner_baud: 115_200,
        }
    }
}

/// Authentication of the PTU link (see `docs/safety.md`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PtuLinkConfig {
    /// File holding the PTU link's shared key as 64 hexadecimal digits, the key provisioned
    /// into the firmware: every frame to the PTU is then signed. Without it the frames go
    /// unsigned (a firmware with a key refuses them).
    pub key_file: Option<PathBuf>,
}

/// Authentication of the planner link (see `docs/safety.md`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlannerLinkConfig {
    /// File holding the shared key as 64 hexadecimal digits; without it the link is
    /// unauthenticated (anyone who can write the port commands motion).
    pub key_file: Option<PathBuf>,
    /// How far a planner's clock may lag the daemon's, s: after a restart, signed frames
    /// whose counter (µs since the Unix epoch) is older than the start minus this are refused.
    pub clock_tolerance_s: f64,
}

impl Default for PlannerLinkConfig {
    fn default() -> Self {
        Self {
            key_file: None,
            clock_tolerance_s: 60.0,
        }
    }
}

/// Where a risk job's depth map comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DepthSource {
    /// Depth camera frames only; cells it cannot range stay without depth.
    Camera,
    /// The LRF, one sweep per grid row (no camera needed).
    Lrf,
    /// Depth camera frames, then LRF rows over the cells the camera could not range; the LRF
    /// alone when the head has no camera.
    Auto,
}

impl DepthSource {
    /// The name used in the configuration and the report.
    pub fn name(self) -> &'static str {
        match self {
            DepthSource::Camera => "camera",
            DepthSource::Lrf => "lrf",
            DepthSource::Auto => "auto",
        }
    }
}

/// How the depth camera is used.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DepthCameraConfig {
    /// The camera's pose on the head (on the tilt stage).
    pub mount: crate::devices::depthcam::CameraMount,
    /// Longest wait for one frame, ms.
    pub timeout_ms: u64,
    /// Exposure to arrival of a frame, ms.
    pub latency_ms: f64,
    /// Wait after the PTU arrives before the first frame, ms (the head rings down).
    pub settle_ms: u64,
    /// Frames fused per pose (the per-cell robust mean over all of them averages the noise).
    pub frames_per_pose: usize,
    /// Overlap between neighbouring frames and beyond the window's edges, degrees.
    pub overlap_deg: f64,
    /// Pixels a cell needs to get a camera range.
    pub min_points: usize,
    /// Every how many gap rows the LRF probes a gap first (`auto`): the rows between are
    /// swept only next to a probe row that found a surface. 1 sweeps every gap row.
    pub gap_probe_every: usize,
}

impl Default for DepthCameraConfig {
    fn default() -> Self {
        Self {
            mount: Default::default(),
            timeout_ms: 2000,
            latency_ms: 40.0,
            settle_ms: 150,
            frames_per_pose: 24,
            overlap_deg: 2.0,
            min_points: 2,
            gap_probe_every: 3,
        }
    }
}

/// Everything the daemon needs to know.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DaemonConfig {
    /// Journals and reports go to `<data_dir>/jobs/<job_id>/`.
    pub data_dir: PathBuf,
    /// Where the head sits in the world.
    pub head: HeadGeometry,
    /// PTU soft limits and dynamics (sent to the firmware at start).
    pub limits: PtuLimits,
    /// Boxes the beams must never enter.
    pub keep_out: Vec<KeepOut>,
    /// Planner settings.
    pub planner: PlannerConfig,
    /// Raster parameters used when a request leaves them at 0.
    pub raster: LevelParams,
    /// RMLD native rate, Hz.
    pub rmld_rate_hz: f64,
    /// LRF native rate, Hz.
    pub lrf_rate_hz: f64,
    /// RMLD latency (sample to arrival), ms.
    pub rmld_latency_ms: f64,
    /// LRF latency (measurement to arrival), ms.
    pub lrf_latency_ms: f64,
    /// PTU heartbeat period, ms (the firmware watchdog is 250 ms).
    pub heartbeat_ms: u64,
    /// PTU command timeout, ms.
    pub command_timeout_ms: u64,
    /// Retries of idempotent PTU commands.
    pub command_retries: u32,
    /// PTU telemetry rate, Hz.
    pub telemetry_hz: u16,
    /// Depth scan grid step, degrees (requests may override it).
    pub depth_resolution_deg: f64,
    /// Where a risk job's depth map comes from.
    pub depth_source: DepthSource,
    /// The depth camera's use.
    pub depth_camera: DepthCameraConfig,
    /// Window used when a request's window is empty (all zero).
    pub default_window: Option<Window>,
    /// Half-width of a confirm job's window, degrees (requests may override it).
    pub confirm_radius_deg: f64,
    /// Readings per journal fsync batch (events wait for the fsync).
    pub journal_batch: usize,
    /// Silence of the planner link that started the running job after which the job pauses
    /// (dead-man), s; a waiting client keeps the link alive by polling. 0 disables it.
    pub planner_silence_timeout_s: f64,
    /// Finest line spacing a request may ask for, degrees.
    pub min_spacing_deg: f64,
    /// Longest job a request may start, seconds of estimated plan time.
    pub max_job_s: f64,
    /// Ports.
    pub ports: PortsConfig,
    /// Authentication of the planner link.
    pub planner_link: PlannerLinkConfig,
    /// Authentication of the PTU link.
    pub ptu_link: PtuLinkConfig,
    /// Job recordings (`recording.mcap`) and the live Foxglove view.
    pub recording: crate::record::RecordingConfig,
    /// Triangulation of leaks seen from several head poses.
    pub triangulation: TriangulationConfig,
}

impl Default for DaemonConfig {
    fn default() -> Self {
        Self {
            data_dir: PathBuf::from("apache-data"),
            head: HeadGeometry::default(),
            limits: PtuLimits::default(),
            keep_out: Vec::new(),
            planner: PlannerConfig::default(),
            raster: LevelParams {
                spacing_deg: 1.0,
                velocity_deg_s: 10.0,
            },
            rmld_rate_hz: 10.0,
            lrf_rate_hz: 100.0,
            rmld_latency_ms: 0.0,
            lrf_latency_ms: 0.0,
            heartbeat_ms: 50,
            command_timeout_ms: 200,
            command_retries: 3,
            telemetry_hz: 100,
            depth_resolution_deg: 0.5,
            depth_source: DepthSource::Auto,
            depth_camera: DepthCameraConfig::default(),
            default_window: None,
            confirm_radius_deg: 3.0,
            journal_batch: 10,
            planner_silence_timeout_s: 5.0,
            min_spacing_deg: 0.05,
            max_job_s: 4.0 * 3600.0,
            ports: PortsConfig::default(),
            planner_link: PlannerLinkConfig::default(),
            ptu_link: PtuLinkConfig::default(),
            recording: Default::default(),
            triangulation: TriangulationConfig::default(),
        }
    }
}

/// A configuration that could not be read or is unusable.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The TOML is malformed or has unknown keys.
    #[error("{file}: {error}")]
    Toml {
        /// File name.
        file: String,
        /// Parser error (names the key and line).
        error: toml::de::Error,
    },
    /// The file could not be read.
    #[error("{file}: {error}")]
    Io {
        /// File name.
        file: String,
        /// I/O error.
        error: std::io::Error,
    },
    /// A value is out of range.
    #[error("invalid configuration: {0}")]
    Invalid(String),
}

impl DaemonConfig {
    /// Parses a TOML document (`file` names it in errors).
    ///
    /// ```
    /// use apache_daemon::DaemonConfig;
    /// let c = DaemonConfig::from_toml_str(
    ///     "heartbeat_ms = 40\n[[keep_out]]\npan_deg = [-5.0, 5.0]\ntilt_deg = [10.0, 20.0]\n",
    ///     "head.toml",
    /// )
    /// .unwrap();
    /// assert_eq!(c.heartbeat_ms, 40);
    /// assert_eq!(c.rmld_rate_hz, 10.0); // every other key has its default
    /// assert!(DaemonConfig::from_toml_str("heartbeat_ms = 400", "head.toml").is_err());
    /// ```
    pub fn from_toml_str(s: &str, file: &str) -> Result<Self, ConfigError> {
        let cfg: Self = toml::from_str(s).map_err(|error| ConfigError::Toml {
            file: file.to_string(),
            error,
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Reads a TOML file.
    pub fn load(path: &std::path::Path) -> Result<Self, ConfigError> {
        let file = path.display().to_string();
        let s = std::fs::read_to_string(path).map_err(|error| ConfigError::Io {
            file: file.clone(),
            error,
        })?;
        Self::from_toml_str(&s, &file)
    }

    /// The configuration as TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }

    /// Checks the values the daemon relies on.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |m: &str| Err(ConfigError::Invalid(m.to_string()));
        if self.limits.validate().is_err() {
            return bad("limits");
        }
        if self.planner.validate().is_err() {
            return bad("planner");
        }
        let pos = |x: f64| x.is_finite() && x > 0.0;
        if !pos(self.rmld_rate_hz) || self.rmld_rate_hz > 1000.0 {
            return bad("rmld_rate_hz must be in (0, 1000]");
        }
        if !pos(self.lrf_rate_hz) || self.lrf_rate_hz > 10_000.0 {
            return bad("lrf_rate_hz must be in (0, 10000]");
        }
        let latency_ok = |ms: f64| ms.is_finite() && (0.0..1000.0).contains(&ms);
        if !(latency_ok(self.rmld_latency_ms) && latency_ok(self.lrf_latency_ms)) {
            return bad("latencies must be in [0, 1000) ms");
        }
        if self.heartbeat_ms == 0 || self.heartbeat_ms >= 250 {
            return bad("heartbeat_ms must be in 1..250 (the firmware watchdog is 250 ms)");
        }
        if self.command_timeout_ms == 0 {
            return bad("command_timeout_ms must be positive");
        }
        if self.recording.queue == 0 {
            return bad("recording.queue must be positive");
        }
        if let Some(a) = &self.recording.foxglove {
            if a.parse::<std::net::SocketAddr>().is_err() {
                return bad("recording.foxglove must be host:port (an IP address and a port)");
            }
        }
        if !pos(self.depth_resolution_deg) || !pos(self.confirm_radius_deg) {
            return bad("depth_resolution_deg and confirm_radius_deg must be positive");
        }
        let c = &self.depth_camera;
        if c.timeout_ms == 0
            || c.frames_per_pose == 0
            || c.frames_per_pose > 100
            || c.gap_probe_every == 0
            || !(c.overlap_deg.is_finite() && (0.0..=20.0).contains(&c.overlap_deg))
            || !latency_ok(c.latency_ms)
            || c.settle_ms > 10_000
            || !c
                .mount
                .offset_m
                .iter()
                .all(|v| v.is_finite() && v.abs() < 2.0)
        {
            return bad(
                "depth_camera: timeout_ms, frames_per_pose (1..=100) and gap_probe_every must be \
                 positive, overlap_deg in [0, 20], latency_ms in [0, 1000), settle_ms at most \
                 10000, mount.offset_m within 2 m",
            );
        }
        if !pos(self.raster.spacing_deg) || !pos(self.raster.velocity_deg_s) {
            return bad("raster spacing and velocity must be positive");
        }
        for k in &self.keep_out {
            let ok = |a: [f64; 2]| a[0].is_finite() && a[1].is_finite() && a[0] < a[1];
            if !ok(k.pan_deg) || !ok(k.tilt_deg) {
                return bad("keep_out boxes need finite [min, max] with min < max");
            }
        }
        let t = &self.triangulation;
        let nonneg = |x: f64| x.is_finite() && x >= 0.0;
        if !(nonneg(t.min_baseline_m)
            && nonneg(t.max_miss_m)
            && nonneg(t.min_uncertainty_deg)
            && t.min_angle_deg.is_finite()
            && (0.0..90.0).contains(&t.min_angle_deg))
        {
            return bad(
                "triangulation: min_baseline_m, max_miss_m and min_uncertainty_deg must be \
                 finite and not negative, min_angle_deg in [0, 90)",
            );
        }
        if self.journal_batch == 0 {
            return bad("journal_batch must be positive");
        }
        let tol = self.planner_link.clock_tolerance_s;
        if !(tol.is_finite() && (0.0..=86_400.0).contains(&tol)) {
            return bad("planner_link.clock_tolerance_s must be in [0, 86400]");
        }
        let t = self.planner_silence_timeout_s;
        if !(t.is_finite() && (0.0..=3600.0).contains(&t)) {
            return bad("planner_silence_timeout_s must be in [0, 3600] (0: off)");
        }
        if !pos(self.min_spacing_deg) || self.min_spacing_deg > 45.0 {
            return bad("min_spacing_deg must be in (0, 45]");
        }
        if !pos(self.max_job_s) {
            return bad("max_job_s must be positive");
        }
        if crate::monitor::wire_limits(&self.limits).is_none() {
            return bad("limits do not fit the PTU's wire units");
        }
        if self.ptu_link.key_file.is_some() && self.ports.ptu_can.is_some() {
            // A keyed firmware takes only stops and GetState over CAN.
            return bad(
                "ptu_link.key_file needs the PTU on its serial port: CAN frames cannot be signed",
            );
        }
        Ok(())
    }

    /// Driver settings derived from this configuration.
    pub fn driver_settings(&self) -> DriverSettings {
        DriverSettings {
            ptu: PtuConfig {
                heartbeat: Duration::from_millis(self.heartbeat_ms),
                command_timeout: Duration::from_millis(self.command_timeout_ms),
                retries: self.command_retries,
                telemetry_hz: self.telemetry_hz,
                key_file: self.ptu_link.key_file.clone(),
                ..PtuConfig::default()
            },
            lrf_rate_hz: self.lrf_rate_hz,
            rmld_rate_hz: self.rmld_rate_hz,
            lrf_latency_s: self.lrf_latency_ms / 1000.0,
            rmld_latency_s: self.rmld_latency_ms / 1000.0,
        }
    }
}

impl Devices {
    /// The three devices over already-open byte streams (serial ports, ptys, in-memory duplex
    /// streams); the PTU speaks COBS frames. A stream that closes cannot be reopened.
    pub fn from_streams<P, L, R>(ptu: P, lrf: L, rmld: R, cfg: &DaemonConfig) -> Self
    where
        P: tokio::io::AsyncRead + tokio::io::AsyncWrite + Send + Unpin + 'static,
        L: tokio::io::AsyncRead + tokio::io::AsyncWrite + Send + Unpin + 'static,
        R: tokio::io::AsyncRead + tokio::io::AsyncWrite + Send + Unpin + 'static,
    {
        Self::from_connectors(
            Arc::new(StreamConnector::new(ptu, "ptu stream")),
            Arc::new(StreamConnector::new(lrf, "lrf stream")),
            Arc::new(StreamConnector::new(rmld, "rmld stream")),
            &cfg.driver_settings(),
        )
    }

    /// The devices of [`Devices::from_streams`] plus a depth camera on its own stream.
    pub fn from_streams_with_camera<P, L, R, C>(
        ptu: P,
        lrf: L,
        rmld: R,
        cam: C,
        cfg: &DaemonConfig,
    ) -> Self
    where
        P: tokio::io::AsyncRead + tokio::io::AsyncWrite + Send + Unpin + 'static,
        L: tokio::io::AsyncRead + tokio::io::AsyncWrite + Send + Unpin + 'static,
        R: tokio::io::AsyncRead + tokio::io::AsyncWrite + Send + Unpin + 'static,
        C: tokio::io::AsyncRead + tokio::io::AsyncWrite + Send + Unpin + 'static,
    {
        Self::from_streams(ptu, lrf, rmld, cfg).with_depth_camera(
            cfg.depth_camera(Arc::new(StreamConnector::new(cam, "depthcam stream"))),
        )
    }
}

impl DaemonConfig {
    /// The depth camera driver on `connector`, with this configuration's settings.
    pub fn depth_camera(
        &self,
        connector: Arc<dyn crate::devices::Connector>,
    ) -> Arc<dyn crate::devices::DepthCamera> {
        let c = &self.depth_camera;
        Arc::new(crate::devices::StreamDepthCamera::new(
            connector,
            crate::devices::depthcam::DepthCamDriverConfig {
                timeout: Duration::from_millis(c.timeout_ms),
                latency: Duration::from_secs_f64(c.latency_ms / 1000.0),
                mount: c.mount,
            },
        ))
    }
}

/// Applies `key.path=value` to a TOML document: the value is parsed as TOML (a number, a bool,
/// an array, a quoted string) or taken as a bare string.
pub fn apply_override(doc: &mut toml::Table, assignment: &str) -> Result<(), ConfigError> {
    let (key, value) = assignment
        .split_once('=')
        .ok_or_else(|| ConfigError::Invalid(format!("override {assignment:?} is not key=value")))?;
    let parsed: toml::Value = toml::from_str::<toml::Table>(&format!("v = {value}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(value.to_string()));
    let parts: Vec<&str> = key.trim().split('.').collect();
    let mut table = doc;
    for (i, p) in parts.iter().enumerate() {
        if p.is_empty() {
            return Err(ConfigError::Invalid(format!("bad key {key:?}")));
        }
        if i + 1 == parts.len() {
            table.insert(p.to_string(), parsed);
            return Ok(());
        }
        let entry = table
            .entry(p.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        table = entry
            .as_table_mut()
            .ok_or_else(|| ConfigError::Invalid(format!("{p} in {key:?} is not a table")))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_round_trips_and_overrides_apply() {
        let d = DaemonConfig::default();
        let s = d.to_toml();
        assert_eq!(DaemonConfig::from_toml_str(&s, "x").unwrap(), d);
        let mut t: toml::Table = toml::from_str(&s).unwrap();
        apply_override(&mut t, "planner.high.spacing_deg=0.5").unwrap();
        apply_override(&mut t, "ports.ptu_serial=/dev/ttyUSB0").unwrap();
        apply_override(&mut t, "keep_out=[{pan_deg=[1.0,2.0],tilt_deg=[0.0,1.0]}]").unwrap();
        let c: DaemonConfig = t.clone().try_into().unwrap();
        assert_eq!(c.planner.high.spacing_deg, 0.5);
        assert_eq!(c.ports.ptu_serial.as_deref(), Some("/dev/ttyUSB0"));
        assert_eq!(c.keep_out.len(), 1);
        apply_override(&mut t, "planner_link.key_file=/etc/apache/planner.key").unwrap();
        let c: DaemonConfig = t.try_into().unwrap();
        assert_eq!(
            c.planner_link.key_file.as_deref(),
            Some(std::path::Path::new("/etc/apache/planner.key"))
        );
        assert_eq!(c.planner_link.clock_tolerance_s, 60.0);
        assert!(
            DaemonConfig::from_toml_str("[planner_link]\nclock_tolerance_s = -1.0\n", "f").is_err()
        );
        assert!(DaemonConfig::from_toml_str("bogus = 1", "f.toml")
            .unwrap_err()
            .to_string()
            .contains("f.toml"));
    }

    #[test]
    fn yaw_rotates_into_world() {
        let h = HeadGeometry {
            position_m: [1.0, 2.0, 3.0],
            yaw_deg: 90.0,
        };
        let w = h.to_world([1.0, 0.0, 0.5]);
        assert!(
            (w[0] - 1.0).abs() < 1e-9 && (w[1] - 3.0).abs() < 1e-9 && (w[2] - 3.5).abs() < 1e-9
        );
    }
}
