//! Generic driver of a line-protocol device (LRF, RMLD): opens the port, starts streaming,
//! cuts the byte stream into lines, parses them with the device's [`LineModel`], stamps each
//! sample with the time its device counter says it was taken and broadcasts it; reopens lost
//! ports and restarts a device that went silent.
//!
//! The device-specific part (command words, parsing) lives in one module per model
//! ([`super::lrf`], [`super::rmld`]), so a different device needs one new module.

use std::fmt::Debug;
use std::sync::Arc;
use std::time::Duration;

use apache_protocol::line::{LineBuffer, LineError};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::sync::{broadcast, watch};
use tokio::time::Instant;
use tracing::Instrument;

use super::{Backoff, Connector, DeviceClock, LinkState};

/// Longest line accepted from any line device (both protocols' maxima are shorter).
pub const LINE_CAPACITY: usize = 256;

/// The device-specific half of a line-protocol driver.
pub trait LineModel: Send + Sync + 'static {
    /// One parsed sample.
    type Sample: Clone + Debug + Send + Sync + 'static;
    /// The line that starts streaming at the native rate.
    fn start_command(&self) -> Vec<u8>;
    /// The line that stops streaming.
    fn stop_command(&self) -> Vec<u8>;
    /// Parses one line (`$...*hh`, without the line ending).
    fn parse(&self, line: &[u8]) -> Result<Self::Sample, LineError>;
    /// The sample's device counter (one count per native sample period, 32 bits), which
    /// stamps it at its own time however late it arrives (see [`DeviceClock`]).
    fn counter(&self, sample: &Self::Sample) -> u32;
}

/// A sample with its host arrival time (tokio clock) and the time it was taken.
#[derive(Debug, Clone)]
pub struct Stamped<S> {
    /// When the line arrived.
    pub arrived: Instant,
    /// When the sample was taken: its device counter mapped onto host time (see
    /// [`DeviceClock`]) minus the configured latency.
    pub taken: Instant,
    /// The sample.
    pub sample: S,
}

/// Settings of one line device.
#[derive(Debug, Clone)]
pub struct LineDeviceConfig {
    /// Name for logs.
    pub name: &'static str,
    /// Native rate, Hz.
    pub rate_hz: f64,
    /// Measurement-to-arrival latency subtracted from the arrival stamp.
    pub latency: Duration,
    /// Silence after which the device counts as lost and is restarted.
    pub silence: Duration,
}

impl LineDeviceConfig {
    /// Settings for a device at `rate_hz` with `latency_s`; silence = 5 sample periods (≥ 0.5 s).
    pub fn for_rate(name: &'static str, rate_hz: f64, latency_s: f64) -> Self {
        let period = 1.0 / rate_hz.clamp(0.01, 10_000.0);
        Self {
            name,
            rate_hz,
            latency: Duration::from_secs_f64(latency_s.clamp(0.0, 10.0)),
            silence: Duration::from_secs_f64((5.0 * period).max(0.5)),
        }
    }

    /// The sample period.
    pub fn period(&self) -> Duration {
        Duration::from_secs_f64(1.0 / self.rate_hz.clamp(0.01, 10_000.0))
    }
}

/// Counters of a line device.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LineStats {
    /// Samples parsed.
    pub samples: u64,
    /// Lines dropped (checksum, framing, fields).
    pub bad_lines: u64,
    /// Port (re)openings.
    pub opens: u64,
}

/// Handle of a line-device driver.
pub struct LineDevice<M: LineModel> {
    samples: broadcast::Sender<Stamped<M::Sample>>,
    latest: watch::Receiver<Option<Stamped<M::Sample>>>,
    link: watch::Receiver<LinkState>,
    stats: watch::Receiver<LineStats>,
    cfg: Arc<LineDeviceConfig>,
    _alive: Arc<watch::Sender<()>>,
}

impl<M: LineModel> Clone for LineDevice<M> {
    fn clone(&self) -> Self {
        Self {
            samples: self.samples.clone(),
            latest: self.latest.clone(),
            link: self.link.clone(),
            stats: self.stats.clone(),
            cfg: self.cfg.clone(),
            _alive: self._alive.clone(),
        }
    }
}

impl<M: LineModel> LineDevice<M> {
    /// Starts the driver.
    pub fn spawn(connector: Arc<dyn Connector>, model: M, cfg: LineDeviceConfig) -> Self {
        let (samples, _) = broadcast::channel(4096);
        let (link_tx, link) = watch::channel(LinkState::Connecting);
        let (stats_tx, stats) = watch::channel(LineStats::default());
        let (alive_tx, alive_rx) = watch::channel(());
        let (latest_tx, latest) = watch::channel(None);
        let span = tracing::info_span!("device", name = cfg.name, port = %connector.describe());
        tokio::spawn(
            driver(
                connector,
                model,
                cfg.clone(),
                (samples.clone(), latest_tx),
                link_tx,
                stats_tx,
                alive_rx,
            )
            .instrument(span),
        );
        Self {
            samples,
            latest,
            link,
            stats,
            cfg: Arc::new(cfg),
            _alive: Arc::new(alive_tx),
        }
    }

    /// A receiver of every sample from now on.
    pub fn subscribe(&self) -> broadcast::Receiver<Stamped<M::Sample>> {
        self.samples.subscribe()
    }

    /// The link's state.
    pub fn link_state(&self) -> LinkState {
        *self.link.borrow()
    }

    /// A receiver of link-state changes.
    pub fn link_watch(&self) -> watch::Receiver<LinkState> {
        self.link.clone()
    }

    /// The newest sample.
    pub fn latest(&self) -> Option<Stamped<M::Sample>> {
        self.latest.borrow().clone()
    }

    /// Counters.
    pub fn stats(&self) -> LineStats {
        *self.stats.borrow()
    }

    /// The driver's settings.
    pub fn config(&self) -> &LineDeviceConfig {
        &self.cfg
    }
}

/// Where a driver publishes: every sample, and the newest one.
type Outputs<S> = (
    broadcast::Sender<Stamped<S>>,
    watch::Sender<Option<Stamped<S>>>,
);

async fn driver<M: LineModel>(
    connector: Arc<dyn Connector>,
    model: M,
    cfg: LineDeviceConfig,
    (out, latest): Outputs<M::Sample>,
    link: watch::Sender<LinkState>,
    stats: watch::Sender<LineStats>,
    mut alive: watch::Receiver<()>,
) {
    let mut backoff = Backoff::default();
    let mut lines: Box<LineBuffer<LINE_CAPACITY>> = Box::new(LineBuffer::new());
    let mut buf = vec![0u8; 1024];
    loop {
        let _ = link.send(LinkState::Connecting);
        let mut stream = tokio::select! {
            s = super::open_with_backoff(connector.as_ref(), &mut backoff) => s,
            _ = alive.changed() => return,
        };
        stats.send_modify(|s| s.opens += 1);
        lines.reset();
        // A reopened port may lead to a restarted device: its counter starts a new epoch.
        let mut clock = DeviceClock::for_rate(cfg.rate_hz);
        tracing::info!("port open");
        let start = model.start_command();
        let mut last_rx = Instant::now();
        let mut need_start = true;
        let mut silent = false;
        loop {
            if need_start {
                need_start = false;
                if let Err(e) = stream.write_all(&start).await {
                    tracing::warn!(error = %e, "write failed; reopening");
                    break;
                }
                let _ = stream.flush().await;
            }
            tokio::select! {
                r = stream.read(&mut buf) => {
                    let n = match r {
                        Ok(0) => { tracing::warn!("port closed; reopening"); break; }
                        Ok(n) => n,
                        Err(e) => { tracing::warn!(error = %e, "read failed; reopening"); break; }
                    };
                    let arrived = Instant::now();
                    for &b in &buf[..n] {
                        match lines.push(b) {
                            None => {}
                            Some(Ok(line)) => match model.parse(line) {
                                Ok(sample) => {
                                    last_rx = arrived;
                                    if silent {
                                        silent = false;
                                        tracing::info!("device back");
                                    }
                                    if *link.borrow() != LinkState::Up {
                                        let _ = link.send(LinkState::Up);
                                    }
                                    stats.send_modify(|s| s.samples += 1);
                                    let at = clock.stamp(u64::from(model.counter(&sample)), arrived);
                                    let taken = at.checked_sub(cfg.latency).unwrap_or(at);
                                    let st = Stamped { arrived, taken, sample };
                                    latest.send_replace(Some(st.clone()));
                                    let _ = out.send(st);
                                }
                                Err(e) => {
                                    stats.send_modify(|s| s.bad_lines += 1);
                                    tracing::debug!(error = %e, "bad line");
                                }
                            },
                            Some(Err(_)) => stats.send_modify(|s| s.bad_lines += 1),
                        }
                    }
                }
                _ = tokio::time::sleep_until(last_rx + cfg.silence) => {
                    // Silent: report it and ask the device to stream again (it may have reset).
                    if !silent {
                        silent = true;
                        tracing::warn!("device silent; restarting stream");
                        let _ = link.send(LinkState::Silent);
                    }
                    last_rx = Instant::now();
                    need_start = true;
                }
                _ = alive.changed() => {
                    let _ = stream.write_all(&model.stop_command()).await;
                    return;
                }
            }
        }
        tokio::select! {
            _ = tokio::time::sleep(backoff.next_delay()) => {}
            _ = alive.changed() => return,
        }
    }
}
