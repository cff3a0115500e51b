//! Fuzzes the daemon's request handler past the link's checks: each input is the postcard
//! payload of one planner `Request`, decoded as the link decodes it and handed to the
//! handler (`DaemonHandle::request`, the path the planner link and the control socket use)
//! of one daemon that lives across inputs, on the simulated head running in real time.
//!
//! Every request must get exactly one response with its id, within 10 s, and never panic
//! the daemon; between requests the simulator's true pose must stay inside the soft limits
//! and out of the configured keep-out box (whatever sequence of goto, jobs, stops, E-stops
//! and resumes the fuzzer finds).
#![no_main]

use std::sync::OnceLock;
use std::time::Duration;

use apache_daemon::devices::Devices;
use apache_daemon::{Daemon, DaemonConfig, DaemonHandle, KeepOut};
use apache_hil_sim::ports::{self, InMemoryConfig, SimControl};
use apache_hil_sim::scene::Scene;
use apache_hil_sim::world::{World, WorldConfig};
use apache_protocol::frame::{self, RawFrame};
use apache_protocol::planner::Request;
use libfuzzer_sys::fuzz_target;

/// The keep-out box of the fuzzed daemon, degrees: clear of the simulated PTU's power-up
/// pose (pan 23.4°, tilt -7.9°) and of the homing paths from it, which no gate can check
/// (docs/safety.md).
const BOX_PAN: [f64; 2] = [-30.0, -20.0];
const BOX_TILT: [f64; 2] = [-10.0, 10.0];

struct Rig {
    rt: tokio::runtime::Runtime,
    daemon: DaemonHandle,
    sim: SimControl,
    limits: ([f64; 2], [f64; 2]),
}

fn rig() -> &'static Rig {
    static RIG: OnceLock<Rig> = OnceLock::new();
    RIG.get_or_init(|| {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .expect("tokio");
        let dir = std::env::temp_dir().join(format!("apache-fuzz-daemon-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let cfg = DaemonConfig {
            data_dir: dir,
            keep_out: vec![KeepOut {
                pan_deg: BOX_PAN,
                tilt_deg: BOX_TILT,
            }],
            // Short jobs only: the fuzzer should not wait hours for a raster to end.
            max_job_s: 120.0,
            planner_silence_timeout_s: 0.0,
            ..DaemonConfig::default()
        };
        let limits = (cfg.limits.pan_deg, cfg.limits.tilt_deg);
        let (daemon, sim) = rt.block_on(async {
            let world = World::new(Scene::paper_lab(), WorldConfig::default());
            let h = ports::spawn_in_memory(world, InMemoryConfig::default());
            let sim = h.control.clone();
            let devices = Devices::from_streams(h.ptu, h.lrf, h.rmld, &cfg);
            let d = Daemon::start(cfg, devices).await.expect("daemon starts");
            (d, sim)
        });
        Rig {
            rt,
            daemon,
            sim,
            limits,
        }
    })
}

fuzz_target!(|data: &[u8]| {
    let raw = RawFrame {
        seq: 0,
        payload: data,
        signature: None,
    };
    let Ok((_, req)) = frame::decode::<Request>(raw) else {
        return;
    };
    let r = rig();
    let id = req.id;
    let resp = r
        .rt
        .block_on(async { tokio::time::timeout(Duration::from_secs(10), r.daemon.request(req)).await })
        .expect("the request handler answers within 10 s");
    assert_eq!(resp.id, id);
    let (pan, tilt) = r.sim.pose_deg();
    let ([p0, p1], [t0, t1]) = r.limits;
    let tol = 0.1;
    assert!(
        pan >= p0 - tol && pan <= p1 + tol && tilt >= t0 - tol && tilt <= t1 + tol,
        "the head is at ({pan}, {tilt}), outside the soft limits"
    );
    let inside = pan > BOX_PAN[0] + tol
        && pan < BOX_PAN[1] - tol
        && tilt > BOX_TILT[0] + tol
        && tilt < BOX_TILT[1] - tol;
    assert!(!inside, "the head is at ({pan}, {tilt}), inside the keep-out box");
});
