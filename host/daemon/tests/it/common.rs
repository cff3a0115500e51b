//! Shared harness of the daemon tests: a simulated world over in-memory streams, the daemon
//! on top, and a small planner client speaking frames over a duplex stream.
#![allow(dead_code, missing_docs)]

use std::future::Future;
use std::path::PathBuf;
use std::time::Duration;

use apache_daemon::devices::Devices;
use apache_daemon::{Daemon, DaemonConfig, DaemonHandle};
use apache_hil_sim::ports::{self, SimHandles, SimRunner};
use apache_hil_sim::scene::Scene;
use apache_hil_sim::world::{World, WorldConfig};
use apache_protocol::frame::{self, Decoder, MAX_PLANNER_FRAME};
use apache_protocol::planner::{
    Event, HeadToPlanner, InspectionRequest, JobState, LineParams, Request, RequestBody, Response,
    ResponseBody, RiskParams, Strategy, Window,
};
use apache_protocol::ptu::PanTilt;
use tokio::io::{AsyncReadExt, AsyncWriteExt, DuplexStream};

/// What every daemon test sets up: a fresh data dir `name`, a paper-lab simulator with
/// `world_cfg` (its handles and runner) and the daemon config on that dir.
pub fn rig(
    name: &str,
    world_cfg: WorldConfig,
) -> (PathBuf, SimHandles, SimRunner<DuplexStream>, DaemonConfig) {
    let dir = data_dir(name);
    let (h, runner) = sim(world(world_cfg));
    let cfg = config(&dir);
    (dir, h, runner, cfg)
}

pub fn world(cfg: WorldConfig) -> World {
    World::new(Scene::paper_lab(), cfg)
}

pub fn sim(world: World) -> (SimHandles, SimRunner<DuplexStream>) {
    ports::in_memory(world, ports::InMemoryConfig::default())
}

pub fn data_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("apache-daemon-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

pub fn config(dir: &std::path::Path) -> DaemonConfig {
    DaemonConfig {
        data_dir: dir.to_path_buf(),
        depth_resolution_deg: 1.0,
        ..DaemonConfig::default()
    }
}

/// Starts the daemon on `devices` and connects a planner client to it.
pub async fn start_with(cfg: &DaemonConfig, devices: Devices) -> (DaemonHandle, Client) {
    let d = Daemon::start(cfg.clone(), devices).await.unwrap();
    let c = Client::connect(&d);
    (d, c)
}

/// Starts the daemon on the simulator's three serial streams and connects a planner client.
pub async fn start(h: SimHandles, cfg: &DaemonConfig) -> (DaemonHandle, Client) {
    let devices = Devices::from_streams(h.ptu, h.lrf, h.rmld, cfg);
    start_with(cfg, devices).await
}

/// Runs `test` while the simulator runs (the simulator never ends first), then removes `dir`.
pub async fn drive(
    runner: SimRunner<DuplexStream>,
    dir: &std::path::Path,
    test: impl Future<Output = ()>,
) {
    tokio::select! { _ = runner.run() => unreachable!(), _ = test => {} }
    let _ = std::fs::remove_dir_all(dir);
}

/// The small window around the paper-lab sample cell (pan ≈ 5.6°, tilt ≈ -2.6°).
pub fn small_window() -> Window {
    Window {
        min: PanTilt::new(1_000, -6_000),
        max: PanTilt::new(10_000, 1_000),
    }
}

pub fn raster(job_id: u32) -> RequestBody {
    RequestBody::StartInspection(InspectionRequest {
        job_id,
        window: small_window(),
        strategy: Strategy::Raster(LineParams {
            spacing: 1_000,
            velocity: 10_000,
        }),
        depth_resolution: 0,
    })
}

pub fn risk(job_id: u32) -> RequestBody {
    RequestBody::StartInspection(InspectionRequest {
        job_id,
        window: small_window(),
        strategy: Strategy::RiskBased(RiskParams {
            adaptive: true,
            ..Default::default()
        }),
        // Fine enough for the 10 cm pipe under the cell to show up as a cylinder.
        depth_resolution: 250,
    })
}

/// A planner client over a duplex stream served by the daemon.
pub struct Client {
    io: DuplexStream,
    dec: Box<Decoder<HeadToPlanner, MAX_PLANNER_FRAME>>,
    next_id: u32,
    pub events: Vec<Event>,
}

impl Client {
    pub fn connect(d: &DaemonHandle) -> Self {
        let (a, b) = tokio::io::duplex(1 << 20);
        d.serve_planner(b);
        Self {
            io: a,
            dec: Box::new(Decoder::new()),
            next_id: 1,
            events: Vec::new(),
        }
    }

    pub async fn send_raw(&mut self, bytes: &[u8]) {
        self.io.write_all(bytes).await.unwrap();
    }

    pub async fn request(&mut self, body: RequestBody) -> ResponseBody {
        let id = self.next_id;
        self.next_id += 1;
        let mut out = vec![0u8; MAX_PLANNER_FRAME];
        let n = frame::encode(0, &Request { id, body }, &mut out).unwrap();
        self.io.write_all(&out[..n]).await.unwrap();
        loop {
            let r = self.next().await.expect("link closed");
            if let HeadToPlanner::Response(Response { id: rid, body }) = r {
                assert_eq!(rid, id, "responses come in request order");
                return body;
            }
        }
    }

    /// The next message (events are also recorded).
    pub async fn next(&mut self) -> Option<HeadToPlanner> {
        let mut b = [0u8; 1];
        loop {
            if self.io.read(&mut b).await.ok()? == 0 {
                return None;
            }
            if let Some(Ok((_, m))) = self.dec.push(b[0]) {
                if let HeadToPlanner::Event(e) = &m {
                    self.events.push(e.clone());
                }
                return Some(m);
            }
        }
    }

    /// Reads messages until `timeout` of (simulated) time passes.
    pub async fn drain_for(&mut self, timeout: Duration) {
        let _ = tokio::time::timeout(timeout, async { while self.next().await.is_some() {} }).await;
    }

    /// Polls `ListJobs` until the job is in `state` (events keep being recorded).
    pub async fn wait_job(&mut self, job_id: u32, state: JobState, timeout: Duration) -> bool {
        let t0 = tokio::time::Instant::now();
        while tokio::time::Instant::now() - t0 < timeout {
            if let ResponseBody::Jobs { jobs, .. } =
                self.request(RequestBody::ListJobs { start: 0 }).await
            {
                if jobs.iter().any(|j| j.job_id == job_id && j.state == state) {
                    return true;
                }
            }
            self.drain_for(Duration::from_millis(500)).await;
        }
        false
    }

    /// Starts a job with `body`, asserts it is accepted as `job_id` and waits for it to be Done.
    pub async fn run_job(&mut self, body: RequestBody, job_id: u32, timeout: Duration) {
        assert_eq!(
            self.request(body).await,
            ResponseBody::JobStarted { job_id }
        );
        assert!(
            self.wait_job(job_id, JobState::Done, timeout).await,
            "job done"
        );
    }

    pub fn gas_indices(&self, job_id: u32) -> Vec<u32> {
        self.events
            .iter()
            .filter_map(|e| match e {
                Event::GasReading {
                    job_id: j, index, ..
                } if *j == job_id => Some(*index),
                _ => None,
            })
            .collect()
    }
}

/// The records of job `job`'s journal, in order (`<crc> <json>` per line; none when absent).
pub fn journal(dir: &std::path::Path, job: u32) -> Vec<serde_json::Value> {
    std::fs::read_to_string(dir.join("jobs").join(job.to_string()).join("journal.jsonl"))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str(l.split_once(' ').map_or(l, |(_, j)| j)).ok())
        .collect()
}

/// An adaptive risk job over paper-lab's bare wall above the pipes (pan -12..6°, tilt
/// 10..24°, a low-risk plane the plan crosses with coarse lines), at a 1° depth grid.
pub fn wall_risk_job(job_id: u32) -> RequestBody {
    RequestBody::StartInspection(InspectionRequest {
        job_id,
        window: Window {
            min: PanTilt::new(-12_000, 10_000),
            max: PanTilt::new(6_000, 24_000),
        },
        strategy: Strategy::RiskBased(RiskParams {
            adaptive: true,
            ..Default::default()
        }),
        depth_resolution: 1_000,
    })
}

pub fn report(dir: &std::path::Path, job: u32) -> serde_json::Value {
    let b = std::fs::read(dir.join("jobs").join(job.to_string()).join("report.json"))
        .expect("report.json");
    serde_json::from_slice(&b).unwrap()
}

/// Whether the report names a leak within `tol` degrees of the paper-lab sample cell.
pub fn finds_cell(report: &serde_json::Value, tol: f64) -> bool {
    let (p, t) = (
        0.4f64.atan2(4.1).to_degrees(),
        (-0.185f64).atan2(4.1195).to_degrees(),
    );
    report["leaks"].as_array().is_some_and(|ls| {
        ls.iter().any(|l| {
            let dp = l["pan_deg"].as_f64().unwrap_or(1e9) - p;
            let dt = l["tilt_deg"].as_f64().unwrap_or(1e9) - t;
            dp.hypot(dt) < tol
        })
    })
}
