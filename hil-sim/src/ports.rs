//! Running a [`World`] behind byte streams: real pseudo-terminals (the daemon opens them with
//! tokio-serial exactly like `/dev/ttyUSB0`) or in-memory `tokio::io::duplex` streams driven
//! by tokio time, so a whole system runs in simulated time under `tokio::time::pause()`.
//! The PTU is also reachable over an in-process virtual CAN bus ([`SimCan`]).
//!
//! Both kinds run the same loop: every tick (default 1 ms of tokio time) it reads what the
//! host wrote, advances the world by the tick, and writes the devices' output. Output the
//! host does not read is buffered up to [`MAX_PENDING`] bytes per port and dropped beyond,
//! like a UART overrun.
//!
//! [`spawn_in_memory`] / [`spawn_pty`] spawn the loop as a tokio task; [`in_memory`] / [`pty`]
//! hand the runner future back instead, for callers that drive it themselves
//! (`tokio::select!` in a test body). Everything is `Send`; the world sits behind a mutex
//! that the loop takes once per tick and [`SimControl::with`] between ticks.
//!
//! ```
//! use apache_hil_sim::{ports, scene::Scene, world::{World, WorldConfig}};
//! use tokio::io::{AsyncReadExt, AsyncWriteExt};
//!
//! # #[tokio::main(flavor = "current_thread", start_paused = true)]
//! # async fn main() {
//! let world = World::new(Scene::paper_lab(), WorldConfig::default());
//! let mut sim = ports::spawn_in_memory(world, ports::InMemoryConfig::default());
//! sim.lrf.write_all(b"$LRF,D*30\r\n").await.unwrap(); // one measurement
//! let mut buf = [0u8; 64];
//! let n = sim.lrf.read(&mut buf).await.unwrap(); // answered within 10 simulated ms
//! assert!(buf[..n].starts_with(b"$LRF,0,"));
//! sim.control.with(|w| assert!(w.time_s() <= 0.011));
//! # }
//! ```

use std::future::poll_fn;
use std::pin::Pin;
use std::sync::{Arc, Mutex, MutexGuard};
use std::task::Poll;
use std::time::Duration;

use apache_protocol::can::CanFrame;
use tokio::io::{AsyncRead, AsyncWrite, DuplexStream, ReadBuf};
use tokio::sync::mpsc;
use tokio::time::MissedTickBehavior;

use crate::world::{Port, World, STEP_S};

/// Device output bytes buffered per port while the host does not read, before dropping.
pub const MAX_PENDING: usize = 64 * 1024;

/// The same for the depth camera's port, whose frames are tens of kilobytes each: a few
/// frames.
pub const MAX_PENDING_DEPTHCAM: usize = 1 << 20;

/// Number of byte-stream ports (PTU, LRF, RMLD, depth camera).
const PORTS: usize = Port::ALL.len();

/// Frames buffered each way on the virtual CAN bus.
const CAN_QUEUE: usize = 1024;

/// Why the ports could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum PortsError {
    /// A pseudo-terminal could not be created.
    #[error("cannot create a pseudo-terminal for the {port} port: {source}")]
    Pty {
        /// Which port.
        port: &'static str,
        /// The underlying error.
        source: tokio_serial::Error,
    },
    /// The pseudo-terminal has no path name.
    #[error("the {0} pseudo-terminal has no path")]
    NoPath(&'static str),
    /// The SocketCAN interface could not be opened or used.
    #[error("SocketCAN interface {iface}: {source}")]
    Vcan {
        /// The interface name, e.g. `vcan0`.
        iface: String,
        /// The underlying error.
        source: std::io::Error,
    },
}

/// A handle on the running world, for fault injection and ground truth.
///
/// `with` gives exclusive access between two ticks (the closure is synchronous, so the lock
/// is never held across an `.await`).
#[derive(Clone)]
pub struct SimControl {
    world: Arc<Mutex<World>>,
}

/// Locks the world; a panic in another holder does not make the world unusable.
fn lock(world: &Mutex<World>) -> MutexGuard<'_, World> {
    world.lock().unwrap_or_else(|e| e.into_inner())
}

impl std::fmt::Debug for SimControl {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.world.try_lock() {
            Ok(w) => w.fmt(f),
            Err(_) => f.write_str("SimControl(<busy>)"),
        }
    }
}

impl SimControl {
    /// Runs `f` on the world (e.g. `|w| w.ptu.set_estop(true)`).
    pub fn with<R>(&self, f: impl FnOnce(&mut World) -> R) -> R {
        f(&mut lock(&self.world))
    }

    /// Simulated time, s.
    pub fn time_s(&self) -> f64 {
        lock(&self.world).time_s()
    }

    /// The PTU's actual pose `(pan, tilt)`, degrees.
    pub fn pose_deg(&self) -> (f64, f64) {
        lock(&self.world).pose_deg()
    }
}

/// The host's end of the in-process virtual CAN bus to the PTU.
#[derive(Debug)]
pub struct SimCan {
    /// Frames to the PTU (dropped if the bus queue is full).
    pub tx: mpsc::Sender<CanFrame>,
    /// Frames from the PTU.
    pub rx: mpsc::Receiver<CanFrame>,
}

struct CanEnds {
    from_host: mpsc::Receiver<CanFrame>,
    to_host: mpsc::Sender<CanFrame>,
}

fn can_bus() -> (SimCan, CanEnds) {
    let (tx, from_host) = mpsc::channel(CAN_QUEUE);
    let (to_host, rx) = mpsc::channel(CAN_QUEUE);
    (SimCan { tx, rx }, CanEnds { from_host, to_host })
}

/// Configuration of the in-memory ports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InMemoryConfig {
    /// Simulated time advanced per loop iteration (a multiple of 1 ms).
    pub tick: Duration,
    /// Capacity of each duplex stream, bytes.
    pub buffer: usize,
}

impl Default for InMemoryConfig {
    fn default() -> Self {
        InMemoryConfig {
            tick: Duration::from_millis(1),
            buffer: 64 * 1024,
        }
    }
}

/// The host's side of an in-memory simulation.
#[derive(Debug)]
pub struct SimHandles {
    /// The PTU's serial link.
    pub ptu: DuplexStream,
    /// The LRF's serial link.
    pub lrf: DuplexStream,
    /// The RMLD's serial link.
    pub rmld: DuplexStream,
    /// The depth camera's link (grab requests and depth frames).
    pub depthcam: DuplexStream,
    /// The PTU's virtual CAN bus.
    pub can: SimCan,
    /// Fault injection and ground truth.
    pub control: SimControl,
}

/// The simulation loop; poll [`SimRunner::run`] (or let the `spawn_*` functions do it).
pub struct SimRunner<S> {
    world: Arc<Mutex<World>>,
    ports: [S; PORTS],
    can: CanEnds,
    tick: Duration,
    warn_lag: Option<Duration>,
    /// Where the true pose goes after every tick (`--pose-log`).
    pose_log: Option<PoseLog>,
    /// Kept open so the PTY masters never see a hang-up while no host has the port open.
    _keep: Vec<tokio_serial::SerialStream>,
}

/// Ticks between two flushes of the pose log (a reader sees it at most 100 ms late).
const POSE_LOG_FLUSH_TICKS: u64 = 100;

/// The ground-truth pose log: one line `time_s,pan_deg,tilt_deg` per tick.
struct PoseLog {
    out: std::io::BufWriter<Box<dyn std::io::Write + Send>>,
    failed: bool,
}

impl PoseLog {
    fn sample(&mut self, w: &World, flush: bool) {
        use std::io::Write as _;
        if self.failed {
            return;
        }
        let (pan, tilt) = w.pose_deg();
        let mut r = writeln!(self.out, "{:.4},{pan:.5},{tilt:.5}", w.time_s());
        if flush && r.is_ok() {
            r = self.out.flush();
        }
        if let Err(e) = r {
            // The simulation goes on; only the log stops.
            tracing::warn!(error = %e, "pose log write failed; logging stops");
            self.failed = true;
        }
    }
}

/// Builds in-memory ports for `world`; the runner must be polled for anything to happen.
pub fn in_memory(world: World, cfg: InMemoryConfig) -> (SimHandles, SimRunner<DuplexStream>) {
    let world = Arc::new(Mutex::new(world));
    let (ptu_h, ptu_s) = tokio::io::duplex(cfg.buffer);
    let (lrf_h, lrf_s) = tokio::io::duplex(cfg.buffer);
    let (rmld_h, rmld_s) = tokio::io::duplex(cfg.buffer);
    let (cam_h, cam_s) = tokio::io::duplex(cfg.buffer);
    let (can, ends) = can_bus();
    let handles = SimHandles {
        ptu: ptu_h,
        lrf: lrf_h,
        rmld: rmld_h,
        depthcam: cam_h,
        can,
        control: SimControl {
            world: world.clone(),
        },
    };
    let runner = SimRunner {
        world,
        ports: [ptu_s, lrf_s, rmld_s, cam_s],
        can: ends,
        tick: cfg.tick,
        warn_lag: None,
        pose_log: None,
        _keep: Vec::new(),
    };
    (handles, runner)
}

/// Builds in-memory ports and spawns the runner as a tokio task.
///
/// # Panics
///
/// Outside a tokio runtime (tokio's rule for `tokio::spawn`).
pub fn spawn_in_memory(world: World, cfg: InMemoryConfig) -> SimHandles {
    let (handles, runner) = in_memory(world, cfg);
    tokio::spawn(runner.run());
    handles
}

/// Paths of the simulator's pseudo-terminals, as printed by the `hil-sim` binary.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct PtyPaths {
    /// The PTU's serial port.
    pub ptu_serial: String,
    /// The LRF's serial port.
    pub lrf_serial: String,
    /// The RMLD's serial port.
    pub rmld_serial: String,
    /// The depth camera's port (empty from a simulator without one).
    #[serde(default)]
    pub depthcam_serial: String,
}

/// Configuration of the pseudo-terminal ports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PtyConfig {
    /// Wall-clock time advanced per loop iteration (a multiple of 1 ms).
    pub tick: Duration,
    /// Log a warning when the loop falls further behind the wall clock than this.
    pub warn_lag: Option<Duration>,
}

impl Default for PtyConfig {
    fn default() -> Self {
        PtyConfig {
            tick: Duration::from_millis(1),
            warn_lag: None,
        }
    }
}

/// The host's side of a pseudo-terminal simulation.
#[derive(Debug)]
pub struct PtyHandles {
    /// The slave paths to open.
    pub paths: PtyPaths,
    /// The PTU's virtual CAN bus.
    pub can: SimCan,
    /// Fault injection and ground truth.
    pub control: SimControl,
}

/// Creates one pseudo-terminal per port and the runner moving bytes between them and `world`.
pub fn pty(
    world: World,
    cfg: PtyConfig,
) -> Result<(PtyHandles, SimRunner<tokio_serial::SerialStream>), PortsError> {
    use tokio_serial::SerialPort;
    let open = |port: Port| -> Result<
        (
            tokio_serial::SerialStream,
            tokio_serial::SerialStream,
            String,
        ),
        PortsError,
    > {
        let (master, slave) =
            tokio_serial::SerialStream::pair().map_err(|source| PortsError::Pty {
                port: port.name(),
                source,
            })?;
        let name = slave.name().ok_or(PortsError::NoPath(port.name()))?;
        Ok((master, slave, name))
    };
    let (m0, s0, ptu_serial) = open(Port::Ptu)?;
    let (m1, s1, lrf_serial) = open(Port::Lrf)?;
    let (m2, s2, rmld_serial) = open(Port::Rmld)?;
    let (m3, s3, depthcam_serial) = open(Port::DepthCam)?;
    let slaves = vec![s0, s1, s2, s3];
    let paths = PtyPaths {
        ptu_serial,
        lrf_serial,
        rmld_serial,
        depthcam_serial,
    };
    let world = Arc::new(Mutex::new(world));
    let (can, ends) = can_bus();
    let handles = PtyHandles {
        paths,
        can,
        control: SimControl {
            world: world.clone(),
        },
    };
    let runner = SimRunner {
        world,
        ports: [m0, m1, m2, m3],
        can: ends,
        tick: cfg.tick,
        warn_lag: cfg.warn_lag,
        pose_log: None,
        _keep: slaves,
    };
    Ok((handles, runner))
}

/// Creates the pseudo-terminals and spawns the runner as a tokio task.
///
/// # Panics
///
/// Outside a tokio runtime.
pub fn spawn_pty(world: World, cfg: PtyConfig) -> Result<PtyHandles, PortsError> {
    let (handles, runner) = pty(world, cfg)?;
    tokio::spawn(runner.run());
    Ok(handles)
}

impl<S> SimRunner<S> {
    /// Writes the PTU's true pose after every tick to `out` (one CSV line
    /// `time_s,pan_deg,tilt_deg`: 1 kHz at the default tick), flushed every 100 ticks; a
    /// failed write stops the log, not the simulation.
    pub fn with_pose_log(mut self, out: Box<dyn std::io::Write + Send>) -> Self {
        self.pose_log = Some(PoseLog {
            out: std::io::BufWriter::new(out),
            failed: false,
        });
        self
    }
}

impl<S: AsyncRead + AsyncWrite + Unpin + Send> SimRunner<S> {
    /// Fault injection and ground truth of the world this runner drives.
    pub fn control(&self) -> SimControl {
        SimControl {
            world: self.world.clone(),
        }
    }

    /// Runs until every serial stream's host end is closed (never, for pseudo-terminals).
    pub async fn run(mut self) {
        let steps = ((self.tick.as_secs_f64() / STEP_S).round() as u64).max(1);
        let mut interval = tokio::time::interval(Duration::from_secs_f64(steps as f64 * STEP_S));
        interval.set_missed_tick_behavior(MissedTickBehavior::Burst);
        let start = tokio::time::Instant::now();
        let mut rbuf = vec![0u8; 4096];
        let mut inbound: [Vec<u8>; PORTS] = Default::default();
        let mut outbound: [Vec<u8>; PORTS] = Default::default();
        let mut can_out = Vec::new();
        let mut closed = [false; PORTS];
        let mut dropped = [0u64; PORTS];
        let mut ticks: u64 = 0;
        loop {
            let due = interval.tick().await;
            ticks += 1;
            if let Some(max) = self.warn_lag {
                let lag = tokio::time::Instant::now().saturating_duration_since(due);
                if lag > max && ticks.is_multiple_of(1000) {
                    tracing::warn!(
                        lag_ms = lag.as_secs_f64() * 1e3,
                        "simulation behind the wall clock"
                    );
                }
            }
            // Host -> world: everything readable now, without waiting.
            poll_fn(|cx| {
                for (i, s) in self.ports.iter_mut().enumerate() {
                    while !closed[i] {
                        let mut rb = ReadBuf::new(&mut rbuf);
                        match Pin::new(&mut *s).poll_read(cx, &mut rb) {
                            Poll::Ready(Ok(())) if rb.filled().is_empty() => closed[i] = true,
                            Poll::Ready(Ok(())) => inbound[i].extend_from_slice(rb.filled()),
                            Poll::Ready(Err(e)) => {
                                tracing::debug!(port = Port::ALL[i].name(), error = %e, "read failed");
                                break;
                            }
                            Poll::Pending => break,
                        }
                    }
                }
                Poll::Ready(())
            })
            .await;
            {
                let mut w = lock(&self.world);
                for port in Port::ALL {
                    let i = port.index();
                    if !inbound[i].is_empty() {
                        w.host_write(port, &inbound[i]);
                        inbound[i].clear();
                    }
                }
                while let Ok(f) = self.can.from_host.try_recv() {
                    w.can_send(f);
                }
                w.step_n(steps);
                if let Some(log) = &mut self.pose_log {
                    log.sample(&w, ticks.is_multiple_of(POSE_LOG_FLUSH_TICKS));
                }
                for port in Port::ALL {
                    w.host_read(port, &mut outbound[port.index()]);
                }
                w.can_recv(&mut can_out);
            }
            for f in can_out.drain(..) {
                // A full queue drops the frame, as a CAN controller's mailbox would.
                let _ = self.can.to_host.try_send(f);
            }
            // World -> host: as much as the streams take now; the rest waits, up to a cap.
            poll_fn(|cx| {
                for (i, s) in self.ports.iter_mut().enumerate() {
                    while !outbound[i].is_empty() && !closed[i] {
                        match Pin::new(&mut *s).poll_write(cx, &outbound[i]) {
                            Poll::Ready(Ok(0)) => break,
                            Poll::Ready(Ok(n)) => {
                                outbound[i].drain(..n);
                            }
                            Poll::Ready(Err(e)) => {
                                tracing::debug!(port = Port::ALL[i].name(), error = %e, "write failed");
                                break;
                            }
                            Poll::Pending => break,
                        }
                    }
                    if closed[i] {
                        outbound[i].clear();
                    }
                    let cap = if i == Port::DepthCam.index() {
                        MAX_PENDING_DEPTHCAM
                    } else {
                        MAX_PENDING
                    };
                    if outbound[i].len() > cap {
                        let excess = outbound[i].len() - cap;
                        outbound[i].drain(..excess);
                        dropped[i] += excess as u64;
                    }
                }
                Poll::Ready(())
            })
            .await;
            if closed.iter().all(|&c| c) {
                tracing::debug!(
                    sim_s = lock(&self.world).time_s(),
                    wall_s = start.elapsed().as_secs_f64(),
                    ?dropped,
                    "all hosts closed their ports; simulation ends"
                );
                return;
            }
        }
    }
}

/// Bridges the virtual CAN bus of a simulation to a Linux SocketCAN interface (e.g. `vcan0`,
/// created with `ip link add dev vcan0 type vcan && ip link set up vcan0`), so a host
/// process can talk to the simulated PTU over real CAN sockets. Runs until the simulation's
/// bus closes; frames the protocol cannot carry (extended ids, remote frames) are skipped.
#[cfg(target_os = "linux")]
pub async fn bridge_socketcan(mut can: SimCan, iface: &str) -> Result<(), PortsError> {
    let err = |source| PortsError::Vcan {
        iface: iface.to_string(),
        source,
    };
    let sock = socketcan::tokio::CanSocket::open(iface).map_err(err)?;
    loop {
        tokio::select! {
            frame = sock.read_frame() => {
                let frame = frame.map_err(err)?;
                match CanFrame::from_frame(&frame) {
                    // A full queue drops the frame, as a controller's mailbox would.
                    Ok(f) => { let _ = can.tx.try_send(f); }
                    Err(e) => tracing::debug!(error = ?e, "socketcan: skipping a frame"),
                }
            }
            frame = can.rx.recv() => {
                let Some(frame) = frame else { return Ok(()) };
                if let Some(f) = frame.to_frame::<socketcan::CanFrame>() {
                    sock.write_frame(f).await.map_err(err)?;
                }
            }
        }
    }
}
