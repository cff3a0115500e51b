//! Job recordings: a job's `recording.mcap` read back (channels, schemas, one reading message
//! per line of readings.jsonl with the same pose), its replay equal to the live report, and
//! the live Foxglove server seen by a WebSocket client (subprotocol `foxglove.sdk.v1`).

use std::collections::BTreeMap;
use std::time::Duration;

use apache_daemon::record::read::{topics, Recording};
use apache_hil_sim::world::WorldConfig;
use apache_protocol::planner::{JobState, ResponseBody};

use crate::common::*;

/// The topics every recording has, with their schema names and encodings.
const TOPICS: [(&str, &str, &str); 11] = [
    (topics::TF, "foxglove.FrameTransforms", "protobuf"),
    (topics::CLOUD, "foxglove.PointCloud", "protobuf"),
    (topics::PLAN, "foxglove.SceneUpdate", "protobuf"),
    (topics::BEAMS, "foxglove.SceneUpdate", "protobuf"),
    (topics::GAS_IMAGE, "foxglove.RawImage", "protobuf"),
    (topics::LEAKS, "foxglove.SceneUpdate", "protobuf"),
    (topics::LOG, "foxglove.Log", "protobuf"),
    (topics::JOB, "apache.Job", "json"),
    (topics::READING, "apache.Reading", "json"),
    (topics::DEPTH, "apache.DepthGrid", "json"),
    (topics::OUTCOME, "apache.ReportInputs", "json"),
];

/// Reads job `job`'s recording and checks it against the job's readings.jsonl and
/// report.json: every topic with its schema, one reading message per line with the same
/// values, poses within the window, and a replay that gives the report back.
fn check_recording(dir: &std::path::Path, job: u32) {
    let jd = dir.join("jobs").join(job.to_string());
    let rec = Recording::read(&jd.join("recording.mcap")).expect("a readable recording");
    for (topic, schema, encoding) in TOPICS {
        let c = rec
            .channels
            .get(topic)
            .unwrap_or_else(|| panic!("no {topic} in {:?}", rec.channels.keys()));
        assert_eq!(c.schema, schema, "{topic}");
        assert_eq!(c.message_encoding, encoding, "{topic}");
        assert!(c.messages > 0, "{topic}");
    }

    // One reading message per line, in the same order, with the same values.
    let text = std::fs::read_to_string(jd.join("readings.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert!(lines.len() > 20, "{} readings", lines.len());
    assert_eq!(rec.readings.len(), lines.len());
    assert_eq!(rec.channels[topics::READING].messages, lines.len());
    for ((index, r), l) in rec.readings.iter().zip(&lines) {
        assert_eq!(u64::from(*index), l["index"].as_u64().unwrap());
        assert_eq!(r.time_s, l["time_s"].as_f64().unwrap());
        assert_eq!(r.pan_deg, l["pan_deg"].as_f64().unwrap());
        assert_eq!(r.tilt_deg, l["tilt_deg"].as_f64().unwrap());
        assert_eq!(r.ppm_m, l["ppm_m"].as_f64().unwrap());
        assert_eq!(r.range_m, l["range_m"].as_f64());
        assert_eq!(u64::from(r.rmld_status), l["rmld_status"].as_u64().unwrap());
        assert_eq!(
            u64::from(r.reflection_pct),
            l["reflection_pct"].as_u64().unwrap()
        );
    }
    // The co-aligned LRF gives most readings a range, and the sim's RMLD a reflection.
    let ranged = rec
        .readings
        .iter()
        .filter(|(_, r)| r.range_m.is_some())
        .count();
    assert!(
        ranged * 2 > rec.readings.len(),
        "{ranged} of {} ranged",
        rec.readings.len()
    );
    assert!(rec.readings.iter().all(|(_, r)| r.reflection_pct > 0));

    // Poses of the transform tree: during the scan, near the window (the ramps overshoot).
    assert!(rec.poses.len() > 10, "{} poses", rec.poses.len());
    assert!(rec.poses.windows(2).all(|w| w[0].0 <= w[1].0));
    let w = small_window();
    let ((p0, t0), (p1, t1)) = (w.min.to_deg(), w.max.to_deg());
    for (_, p) in &rec.poses {
        assert!(p[0].is_finite() && p[1].is_finite());
    }
    let inside = rec
        .poses
        .iter()
        .filter(|(_, p)| {
            p[0] >= p0 - 0.1 && p[0] <= p1 + 0.1 && p[1] >= t0 - 0.1 && p[1] <= t1 + 0.1
        })
        .count();
    assert!(
        inside * 2 > rec.poses.len(),
        "{inside} of {} poses",
        rec.poses.len()
    );

    // The replay rebuilds the live report exactly.
    let (gas, replayed) = rec.replay().expect("the recording replays");
    let live: serde_json::Value = report(dir, job);
    assert_eq!(serde_json::to_value(&replayed).unwrap(), live);
    assert_eq!(gas.leaks().len(), live["leaks"].as_array().unwrap().len());

    // The readings' header sits beside them.
    let meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(jd.join("readings.meta.json")).unwrap()).unwrap();
    assert_eq!(meta["readings"].as_u64().unwrap() as usize, lines.len());
    for k in lines[0].as_object().unwrap().keys() {
        assert!(meta["units"].get(k).is_some(), "no unit for {k}: {meta}");
    }
    assert!(meta["head"]["position_m"].is_array(), "{meta}");
}

#[tokio::test(start_paused = true)]
async fn raster_and_risk_recordings_read_back_and_replay_the_report() {
    let (dir, h, runner, cfg) = rig("recording", WorldConfig::default());
    let test = async {
        let (d, mut c) = start(h, &cfg).await;
        c.run_job(raster(1), 1, Duration::from_secs(300)).await;
        check_recording(&dir, 1);
        c.run_job(risk(2), 2, Duration::from_secs(600)).await;
        check_recording(&dir, 2);
        let r = report(&dir, 2);
        assert!(!r["regions"].as_array().unwrap().is_empty(), "{r}");
        let rec = Recording::read(&dir.join("jobs/2/recording.mcap")).unwrap();
        assert!(
            matches!(rec.depth, Some(Some(_))),
            "a risk job records its depth grid"
        );
        d.shutdown().await;
    };
    drive(runner, &dir, test).await;
}

#[tokio::test(start_paused = true)]
async fn a_job_with_recording_disabled_writes_none() {
    let (dir, h, runner, mut cfg) = rig("no-recording", WorldConfig::default());
    cfg.recording.enabled = false;
    let test = async {
        let (d, mut c) = start(h, &cfg).await;
        c.run_job(raster(1), 1, Duration::from_secs(300)).await;
        assert!(dir.join("jobs/1/report.json").exists());
        assert!(!dir.join("jobs/1/recording.mcap").exists());
        d.shutdown().await;
    };
    drive(runner, &dir, test).await;
}

/// One text message of the Foxglove WebSocket protocol, parsed.
fn op_of(msg: &tokio_tungstenite::tungstenite::Message) -> Option<serde_json::Value> {
    match msg {
        tokio_tungstenite::tungstenite::Message::Text(t) => serde_json::from_str(t.as_str()).ok(),
        _ => None,
    }
}

#[tokio::test(start_paused = true)]
async fn the_live_server_speaks_the_foxglove_websocket_protocol() {
    use futures_util::{SinkExt, StreamExt};
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    use tokio_tungstenite::tungstenite::Message;

    let (dir, h, runner, mut cfg) = rig("live", WorldConfig::default());
    cfg.recording.foxglove = Some("127.0.0.1:0".into());
    let test = async {
        let (d, mut c) = start(h, &cfg).await;
        let port = d.foxglove_port().expect("the live server runs");
        let mut req = format!("ws://127.0.0.1:{port}")
            .into_client_request()
            .unwrap();
        req.headers_mut()
            .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
        let (mut ws, resp) = tokio_tungstenite::connect_async(req).await.unwrap();
        assert_eq!(
            resp.headers()
                .get("Sec-WebSocket-Protocol")
                .and_then(|v| v.to_str().ok()),
            Some("foxglove.sdk.v1")
        );
        let first = ws.next().await.unwrap().unwrap();
        let info = op_of(&first).expect("a text message first");
        assert_eq!(info["op"], "serverInfo", "{info}");
        assert_eq!(info["name"], "apache-head", "{info}");

        // A job's channels are advertised when it starts.
        assert_eq!(
            c.request(raster(1)).await,
            ResponseBody::JobStarted { job_id: 1 }
        );
        let mut channels: BTreeMap<String, u64> = BTreeMap::new();
        let mut schemas: BTreeMap<String, (String, String)> = BTreeMap::new();
        while !TOPICS.iter().all(|(t, _, _)| channels.contains_key(*t)) {
            let m = tokio::time::timeout(Duration::from_secs(60), ws.next())
                .await
                .expect("advertised in time")
                .unwrap()
                .unwrap();
            if let Some(v) = op_of(&m).filter(|v| v["op"] == "advertise") {
                for ch in v["channels"].as_array().unwrap() {
                    let topic = ch["topic"].as_str().unwrap().to_string();
                    channels.insert(topic.clone(), ch["id"].as_u64().unwrap());
                    schemas.insert(
                        topic,
                        (
                            ch["schemaName"].as_str().unwrap_or_default().to_string(),
                            ch["encoding"].as_str().unwrap_or_default().to_string(),
                        ),
                    );
                }
            }
        }
        for (topic, schema, encoding) in TOPICS {
            assert_eq!(
                schemas[topic],
                (schema.to_string(), encoding.to_string()),
                "{topic}"
            );
        }
        let sub = serde_json::json!({
            "op": "subscribe",
            "subscriptions": [{"id": 7, "channelId": channels[topics::READING]}],
        });
        ws.send(Message::text(sub.to_string())).await.unwrap();
        // Binary message data: opcode 1, subscription id, log time, the JSON reading.
        let payload = loop {
            let m = tokio::time::timeout(Duration::from_secs(60), ws.next())
                .await
                .expect("a reading in time")
                .unwrap()
                .unwrap();
            if let Message::Binary(b) = m {
                assert_eq!(b[0], 1, "message data opcode");
                assert_eq!(u32::from_le_bytes(b[1..5].try_into().unwrap()), 7);
                break b[13..].to_vec();
            }
        };
        let reading: serde_json::Value = serde_json::from_slice(&payload).unwrap();
        assert!(reading["ppm_m"].as_f64().is_some(), "{reading}");
        assert!(reading["index"].as_u64().is_some(), "{reading}");
        assert!(
            c.wait_job(1, JobState::Done, Duration::from_secs(300))
                .await
        );
        drop(ws);
        d.shutdown().await;
    };
    drive(runner, &dir, test).await;
}
