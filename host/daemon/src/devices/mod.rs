//! Device drivers of the head: the PTU (over serial frames or CAN), the LRF, the RMLD and the
//! depth camera.
//!
//! Every driver runs as a background tokio task that owns its port, reopens it with backoff
//! when it is lost, and hands time-stamped data to the daemon through a small handle
//! ([`Ptu`], [`LineDevice`]). The daemon only ever sees the handles, so it cannot tell a
//! tokio-serial port from an in-memory stream, or a serial PTU from a CAN one.
//!
//! Transports are narrow seams: a [`Connector`] opens a byte stream (serial path, an
//! already-open stream, or a channel of streams for tests), a [`ptu::PtuTransport`] carries
//! PTU commands and replies (COBS frames over a byte stream, or CAN frames over a
//! [`can::CanBus`]).

pub mod can;
pub mod clock;
pub mod depthcam;
pub mod line;
pub mod lrf;
pub mod ptu;
pub mod rmld;
pub mod telemetry;

use std::future::Future;
use std::io;
use std::pin::Pin;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncWrite};
use tokio::sync::mpsc;

pub use clock::DeviceClock;
pub use depthcam::{DepthCamera, DepthFrame, StreamDepthCamera};
pub use line::{LineDevice, LineDeviceConfig, LineModel, Stamped};
pub use lrf::{LrfModel, LrfSample};
pub use ptu::{Ptu, PtuConfig, PtuError};
pub use rmld::{RmldModel, RmldSample};
pub use telemetry::TelemetryRing;

/// A bidirectional async byte stream (serial port, pseudo-terminal, `tokio::io::duplex`).
pub trait AsyncStream: AsyncRead + AsyncWrite + Send + Unpin {}
impl<T: AsyncRead + AsyncWrite + Send + Unpin> AsyncStream for T {}

/// A boxed [`AsyncStream`], what a [`Connector`] hands out.
pub type BoxStream = Box<dyn AsyncStream>;

/// The future a [`Connector`] returns.
pub type OpenFuture<'a> = Pin<Box<dyn Future<Output = io::Result<BoxStream>> + Send + 'a>>;

/// Opens (and reopens, after a loss) the byte stream of one device.
pub trait Connector: Send + Sync + 'static {
    /// Opens the port; called again with backoff whenever the stream is lost.
    fn open(&self) -> OpenFuture<'_>;
    /// A name for logs (the path, "in-memory", ...).
    fn describe(&self) -> String;
}

/// A serial port opened with tokio-serial.
#[derive(Debug, Clone)]
pub struct SerialConnector {
    /// Device path (`/dev/ttyUSB0`, a pty slave).
    pub path: String,
    /// Baud rate.
    pub baud: u32,
}

impl Connector for SerialConnector {
    fn open(&self) -> OpenFuture<'_> {
        Box::pin(async move {
            use tokio_serial::SerialPortBuilderExt;
            let port = tokio_serial::new(&self.path, self.baud)
                .timeout(Duration::from_millis(100))
                .open_native_async()
                .map_err(io::Error::other)?;
            Ok(Box::new(port) as BoxStream)
        })
    }

    fn describe(&self) -> String {
        format!("serial {} @ {}", self.path, self.baud)
    }
}

/// An already-open stream: the first `open` returns it, later ones fail (nothing to reopen).
pub struct StreamConnector {
    stream: Mutex<Option<BoxStream>>,
    name: String,
}

impl StreamConnector {
    /// Wraps one stream.
    pub fn new<S: AsyncStream + 'static>(stream: S, name: &str) -> Self {
        Self {
            stream: Mutex::new(Some(Box::new(stream))),
            name: name.to_string(),
        }
    }
}

impl Connector for StreamConnector {
    fn open(&self) -> OpenFuture<'_> {
        let s = self.stream.lock().ok().and_then(|mut g| g.take());
        Box::pin(async move {
            s.ok_or_else(|| io::Error::new(io::ErrorKind::NotConnected, "stream already used"))
        })
    }

    fn describe(&self) -> String {
        self.name.clone()
    }
}

/// Streams delivered over a channel: each `open` waits for the next one (an in-memory device
/// that can be unplugged and replugged, as a USB adapter can).
pub struct ChannelConnector {
    rx: tokio::sync::Mutex<mpsc::Receiver<BoxStream>>,
    name: String,
}

impl ChannelConnector {
    /// A connector and the sender that plugs new streams into it.
    pub fn new(name: &str) -> (Self, mpsc::Sender<BoxStream>) {
        let (tx, rx) = mpsc::channel(4);
        (
            Self {
                rx: tokio::sync::Mutex::new(rx),
                name: name.to_string(),
            },
            tx,
        )
    }
}

impl Connector for ChannelConnector {
    fn open(&self) -> OpenFuture<'_> {
        Box::pin(async move {
            self.rx
                .lock()
                .await
                .recv()
                .await
                .ok_or_else(|| io::Error::new(io::ErrorKind::NotConnected, "no more streams"))
        })
    }

    fn describe(&self) -> String {
        self.name.clone()
    }
}

/// Reconnect backoff: doubles from `min` to `max`.
#[derive(Debug, Clone, Copy)]
pub struct Backoff {
    next: Duration,
    min: Duration,
    max: Duration,
}

impl Backoff {
    /// A backoff from `min` up to `max`.
    pub fn new(min: Duration, max: Duration) -> Self {
        Self {
            next: min,
            min,
            max,
        }
    }

    /// The delay before the next attempt (and doubles the one after).
    pub fn next_delay(&mut self) -> Duration {
        let d = self.next;
        self.next = (self.next * 2).min(self.max);
        d
    }

    /// Back to the shortest delay (after a successful connection).
    pub fn reset(&mut self) {
        self.next = self.min;
    }
}

impl Default for Backoff {
    fn default() -> Self {
        Self::new(Duration::from_millis(50), Duration::from_secs(2))
    }
}

/// Opens `connector`, retrying with `backoff` until it succeeds (logs each failure).
pub async fn open_with_backoff(connector: &dyn Connector, backoff: &mut Backoff) -> BoxStream {
    loop {
        match connector.open().await {
            Ok(s) => {
                backoff.reset();
                return s;
            }
            Err(e) => {
                let d = backoff.next_delay();
                tracing::debug!(port = %connector.describe(), error = %e, retry_in = ?d, "open failed");
                tokio::time::sleep(d).await;
            }
        }
    }
}

/// Whether a device link is usable right now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkState {
    /// Opening (or reopening) the port.
    Connecting,
    /// Open and data is arriving.
    Up,
    /// Open but silent for longer than the device's timeout.
    Silent,
}

/// The three devices of the head, as the daemon uses them.
#[derive(Clone)]
pub struct Devices {
    /// The pan-tilt unit.
    pub ptu: Ptu,
    /// The laser range finder.
    pub lrf: LineDevice<LrfModel>,
    /// The remote methane leak detector.
    pub rmld: LineDevice<RmldModel>,
    /// The depth camera, when the head has one.
    pub depthcam: Option<Arc<dyn DepthCamera>>,
}

/// Driver settings shared by the three devices, taken from the daemon configuration.
#[derive(Debug, Clone)]
pub struct DriverSettings {
    /// PTU driver settings.
    pub ptu: PtuConfig,
    /// LRF native rate, Hz.
    pub lrf_rate_hz: f64,
    /// RMLD native rate, Hz.
    pub rmld_rate_hz: f64,
    /// Latency of an LRF line (measurement to arrival), s.
    pub lrf_latency_s: f64,
    /// Latency of an RMLD line (last sub-reading to arrival), s.
    pub rmld_latency_s: f64,
}

impl Devices {
    /// Starts the drivers over three connectors (the PTU speaking serial frames).
    pub fn from_connectors(
        ptu: Arc<dyn Connector>,
        lrf: Arc<dyn Connector>,
        rmld: Arc<dyn Connector>,
        s: &DriverSettings,
    ) -> Self {
        Self::with_ptu(Ptu::spawn_framed(ptu, s.ptu.clone()), lrf, rmld, s)
    }

    /// Starts the LRF and RMLD drivers next to an already started PTU driver.
    fn with_ptu(
        ptu: Ptu,
        lrf: Arc<dyn Connector>,
        rmld: Arc<dyn Connector>,
        s: &DriverSettings,
    ) -> Self {
        Self {
            ptu,
            lrf: LineDevice::spawn(
                lrf,
                LrfModel,
                LineDeviceConfig::for_rate("lrf", s.lrf_rate_hz, s.lrf_latency_s),
            ),
            rmld: LineDevice::spawn(
                rmld,
                RmldModel,
                LineDeviceConfig::for_rate("rmld", s.rmld_rate_hz, s.rmld_latency_s),
            ),
            depthcam: None,
        }
    }

    /// The same devices with a depth camera.
    pub fn with_depth_camera(mut self, cam: Arc<dyn DepthCamera>) -> Self {
        self.depthcam = Some(cam);
        self
    }

    /// Starts the drivers with the PTU on a CAN bus.
    pub fn with_can_ptu<B: can::CanOpener>(
        ptu: B,
        lrf: Arc<dyn Connector>,
        rmld: Arc<dyn Connector>,
        s: &DriverSettings,
    ) -> Self {
        Self::with_ptu(Ptu::spawn_can(ptu, s.ptu.clone()), lrf, rmld, s)
    }
}
