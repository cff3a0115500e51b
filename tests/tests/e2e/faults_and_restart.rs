//! A risk-based inspection over real PTYs survives what a field robot sees: 1 % byte loss on
//! every device link, a 3 s RMLD silence, a 3 s PTU link disconnect, and one `kill -9` of the
//! daemon mid-scan followed by a restart and `apache-ctl resume`. The job completes, every
//! reading the planner saw (a `GasReading` event is the acknowledgement) is in the final
//! record, and no reading's pose ever left the PTU's soft limits.

use std::collections::BTreeMap;
use std::time::Duration;

use apache_client::PlannerClient;
use apache_protocol::planner::{Event, HeadFault, InspectionRequest, RiskParams, Strategy, Window};
use apache_protocol::units::{mdeg_to_deg, wire_to_ppm_m};
use apache_tests::{ctl_json, scene, start_head, start_sim};

use crate::scratch;
use serde_json::Value;

/// Fault schedule in simulated seconds since hil-sim started (real time: `--realtime`).
/// On this scene the depth scan runs from ~2 s to ~28 s and the gas scan follows; the kill
/// comes ~2 s into the gas scan. So the PTU disconnect hits the depth scan and the RMLD
/// silence hits the resumed gas scan.
const FAULTS: &str = r#"
seed = 11
[ptu]
loss_rate = 0.01
disconnect = [{ from_s = 9.0, to_s = 12.0 }]
[lrf]
loss_rate = 0.01
[rmld]
loss_rate = 0.01
[[rmld_silent]]
from_s = 36.0
to_s = 39.0
"#;

/// One acknowledged reading as the planner saw it.
#[derive(Debug, Clone, Copy)]
struct Seen {
    pan_deg: f64,
    tilt_deg: f64,
    ppm_m: f64,
}

fn record(seen: &mut BTreeMap<u32, Seen>, ev: &Event, job: u32) {
    if let Event::GasReading {
        job_id,
        index,
        pose,
        ppm_m_x10,
        ..
    } = ev
    {
        if *job_id == job {
            seen.insert(
                *index,
                Seen {
                    pan_deg: mdeg_to_deg(pose.pan),
                    tilt_deg: mdeg_to_deg(pose.tilt),
                    ppm_m: wire_to_ppm_m(*ppm_m_x10),
                },
            );
        }
    }
}

#[test]
fn inspection_survives_faults_and_a_kill_9() {
    let _one = crate::one_at_a_time();
    let dir = scratch("faults_and_restart");
    let faults = dir.join("faults.toml");
    std::fs::write(&faults, FAULTS).unwrap();
    let faults_arg = faults.to_string_lossy().into_owned();
    let sim = start_sim(&scene("small-lab.toml"), &["--faults", &faults_arg], &dir).unwrap();
    let data = dir.join("data");
    let mut head = start_head(&sim, &data, &[], &dir).unwrap();
    let job = 1u32;

    // Phase 1: start the job with our own client, collect acknowledged readings, then kill -9
    // the daemon once some readings are in.
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let mut seen: BTreeMap<u32, Seen> = BTreeMap::new();
    let mut faults_seen: Vec<HeadFault> = Vec::new();
    rt.block_on(async {
        let port = tokio_serial::SerialStream::open(&tokio_serial::new(&head.planner, 115_200))
            .expect("open the planner PTY");
        let client = PlannerClient::with_timeout(port, Duration::from_secs(10));
        let mut events = client.subscribe();
        let req = InspectionRequest {
            job_id: job,
            window: Window {
                min: apache_client::pan_tilt(0.0, -8.0).unwrap(),
                max: apache_client::pan_tilt(12.0, 3.0).unwrap(),
            },
            strategy: Strategy::RiskBased(RiskParams {
                adaptive: true,
                ..RiskParams::default()
            }),
            depth_resolution: 0,
        };
        assert_eq!(client.inspect(req).await.expect("StartInspection"), job);
        let deadline = tokio::time::Instant::now() + Duration::from_secs(60);
        // The daemon pauses a job whose planner goes silent: keep the link alive.
        let mut keepalive = tokio::time::interval(Duration::from_secs(1));
        while seen.len() < 15 {
            let ev = tokio::select! {
                ev = tokio::time::timeout_at(deadline, events.recv()) => ev,
                _ = keepalive.tick() => {
                    let _ = client.status().await;
                    continue;
                }
            };
            let ev = ev.unwrap_or_else(|_| {
                panic!(
                    "only {} readings within 60 s\n{}",
                    seen.len(),
                    head.proc.log_tail()
                )
            });
            match ev {
                Ok(Event::Fault { code, .. }) => faults_seen.push(code),
                Ok(ev) => record(&mut seen, &ev, job),
                Err(tokio::sync::broadcast::error::RecvError::Lagged(n)) => {
                    panic!("the test lost {n} events")
                }
                Err(e) => panic!("planner link closed: {e}\n{}", head.proc.log_tail()),
            }
        }
        // Drain what is already here: also acknowledged before the kill.
        while let Ok(ev) = events.try_recv() {
            record(&mut seen, &ev, job);
        }
    });
    head.proc.kill9();
    eprintln!(
        "killed the daemon after {} acknowledged readings; faults reported: {faults_seen:?}",
        seen.len()
    );
    // The PTU link cut (9..12 s) falls in the depth scan, before the kill: the injection
    // worked only if the daemon noticed it.
    assert!(
        faults_seen.contains(&HeadFault::PtuLost),
        "the PTU disconnect went unnoticed: {faults_seen:?}"
    );

    // Phase 2: restart on the same data dir; the job is resumable; `apache-ctl resume` runs
    // it to the end.
    let head2 = start_head(&sim, &data, &[], &dir).unwrap();
    let (code, jobs) = ctl_json(&head2.planner, &["jobs"], Duration::from_secs(20), &dir).unwrap();
    assert_eq!(code, 0, "{jobs}");
    let listed = jobs["jobs"]
        .as_array()
        .and_then(|js| js.iter().find(|j| j["job_id"] == job))
        .cloned()
        .unwrap_or(Value::Null);
    assert_eq!(listed["state"], "resumable", "after the restart: {jobs}");
    let (code, done) = ctl_json(
        &head2.planner,
        &["resume", &job.to_string()],
        Duration::from_secs(90),
        &dir,
    )
    .unwrap_or_else(|e| panic!("{e}\n{}", head2.proc.log_tail()));
    assert_eq!(code, 0, "resume failed: {done}\n{}", head2.proc.log_tail());
    assert_eq!(done["state"], "done", "{done}");

    // Every acknowledged reading is in the job's record, unchanged.
    let path = data
        .join("jobs")
        .join(job.to_string())
        .join("readings.jsonl");
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    let mut stored: BTreeMap<u64, Value> = BTreeMap::new();
    for line in text.lines().filter(|l| !l.trim().is_empty()) {
        let v: Value = serde_json::from_str(line)
            .unwrap_or_else(|e| panic!("bad line in {}: {e}: {line}", path.display()));
        let index = v["index"].as_u64().expect("readings carry their index");
        stored.insert(index, v);
    }
    for (index, s) in &seen {
        let r = stored.get(&u64::from(*index)).unwrap_or_else(|| {
            panic!(
                "acknowledged reading {index} is missing from {}",
                path.display()
            )
        });
        let g = |k: &str| r[k].as_f64().unwrap_or(f64::NAN);
        assert!(
            (g("pan_deg") - s.pan_deg).abs() < 0.002
                && (g("tilt_deg") - s.tilt_deg).abs() < 0.002
                && (g("ppm_m") - s.ppm_m).abs() < 0.06,
            "reading {index} changed: saw {s:?}, stored {r}"
        );
    }
    let samples = done["report"]["samples"].as_u64().unwrap_or(0);
    assert!(
        samples as usize >= seen.len(),
        "the report counts {samples} samples, fewer than the {} acknowledged",
        seen.len()
    );
    assert_eq!(
        samples as usize,
        stored.len(),
        "report samples and readings.jsonl disagree"
    );

    // The PTU stayed within its soft limits (pan ±170°, tilt ±60°), judged by the poses every
    // reading was tagged with (hil-sim's ground truth is not exported over its PTYs).
    for r in stored.values() {
        let (p, t) = (
            r["pan_deg"].as_f64().unwrap_or(f64::NAN),
            r["tilt_deg"].as_f64().unwrap_or(f64::NAN),
        );
        assert!(
            (-170.0..=170.0).contains(&p) && (-60.0..=60.0).contains(&t),
            "reading outside the limits: {r}"
        );
    }
    drop(head2);
    drop(sim);
}
