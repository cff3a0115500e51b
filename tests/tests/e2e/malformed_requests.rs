//! Malformed and out-of-range planner requests over the daemon's real planner PTY: random
//! bytes and damaged frames are skipped without killing the link, out-of-range requests
//! (fuzzed from the message types) all get Nacks, and none of them moves the PTU.

use std::time::Duration;

use apache_protocol::frame::{self, Decoder, RawFrame, MAX_PLANNER_FRAME};
use apache_protocol::planner::{
    ConfirmRequest, HeadToPlanner, InspectionRequest, LineParams, ReportPart, Request, RequestBody,
    ResponseBody, RiskParams, Status, Strategy, Window,
};
use apache_protocol::ptu::PanTilt;
use apache_tests::{scene, start_head, start_sim};

use crate::scratch;
use rand::{Rng, RngExt, SeedableRng};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::time::{timeout, Instant};

/// The planner link, raw: we write whatever bytes we like and decode what comes back.
struct RawLink {
    io: tokio_serial::SerialStream,
    dec: Decoder<HeadToPlanner, MAX_PLANNER_FRAME>,
    next_id: u32,
}

impl RawLink {
    async fn write(&mut self, bytes: &[u8]) {
        self.io
            .write_all(bytes)
            .await
            .expect("write to the planner PTY");
        self.io.flush().await.expect("flush the planner PTY");
    }

    async fn send(&mut self, body: RequestBody) -> u32 {
        self.next_id += 1;
        let id = self.next_id;
        let mut buf = vec![0u8; MAX_PLANNER_FRAME];
        let n = frame::encode(1, &Request { id, body }, &mut buf).expect("request fits a frame");
        self.write(&buf[..n]).await;
        id
    }

    /// The response with `id`, skipping events and other responses.
    async fn response(&mut self, id: u32) -> ResponseBody {
        let deadline = Instant::now() + Duration::from_secs(10);
        let mut buf = [0u8; 1024];
        loop {
            let n = timeout(deadline - Instant::now(), self.io.read(&mut buf))
                .await
                .unwrap_or_else(|_| panic!("no response to request {id} within 10 s"))
                .expect("read the planner PTY");
            assert!(n > 0, "the daemon closed the planner link");
            for &b in &buf[..n] {
                if let Some(Ok((_, HeadToPlanner::Response(r)))) = self.dec.push(b) {
                    if r.id == id {
                        return r.body;
                    }
                }
            }
        }
    }

    async fn call(&mut self, body: RequestBody) -> ResponseBody {
        let id = self.send(body).await;
        self.response(id).await
    }

    async fn status(&mut self) -> Status {
        match self.call(RequestBody::GetStatus).await {
            ResponseBody::Status(s) => s,
            other => panic!("GetStatus answered {other:?}"),
        }
    }

    /// The link still works: a ping is answered with its nonce.
    async fn alive(&mut self, nonce: u32) {
        assert_eq!(
            self.call(RequestBody::Ping { nonce }).await,
            ResponseBody::Pong { nonce },
            "the daemon stopped answering after garbage"
        );
    }
}

fn mdeg(deg: f64) -> i32 {
    (deg * 1000.0).round() as i32
}

/// An angle outside `[lo, hi]` degrees, in millidegrees, anywhere up to the i32 range.
fn outside(rng: &mut impl Rng, lo: f64, hi: f64) -> i32 {
    let beyond = if rng.random_bool(0.5) {
        rng.random_range(0.01..5.0)
    } else {
        rng.random_range(5.0..2_000_000.0)
    };
    if rng.random_bool(0.5) {
        mdeg(hi + beyond)
    } else {
        mdeg(lo - beyond)
    }
}

fn pose(rng: &mut impl Rng) -> PanTilt {
    PanTilt {
        pan: mdeg(rng.random_range(-20.0..20.0)),
        tilt: mdeg(rng.random_range(-20.0..20.0)),
    }
}

/// A pose outside the soft limits (pan ±170°, tilt ±60°).
fn beyond_limits(rng: &mut impl Rng) -> PanTilt {
    let mut p = pose(rng);
    if rng.random_bool(0.5) {
        p.pan = outside(rng, -170.0, 170.0);
    } else {
        p.tilt = outside(rng, -60.0, 60.0);
    }
    p
}

/// A pose outside the soft limits or inside the test's keep-out box.
fn bad_target(rng: &mut impl Rng) -> PanTilt {
    if rng.random_bool(0.67) {
        beyond_limits(rng)
    } else {
        PanTilt {
            pan: mdeg(rng.random_range(31.0..39.0)),
            tilt: mdeg(rng.random_range(-4.0..4.0)),
        }
    }
}

/// A request that must be refused: out of limits, into the keep-out box, an inverted window,
/// or an unknown job.
fn bad_request(rng: &mut impl Rng) -> RequestBody {
    let line = LineParams {
        spacing: rng.random_range(500..4000),
        velocity: rng.random_range(5_000..40_000),
    };
    let strategy = if rng.random_bool(0.5) {
        Strategy::Raster(line)
    } else {
        Strategy::RiskBased(RiskParams::default())
    };
    let job_id = rng.random_range(1000..u32::MAX);
    match rng.random_range(0..8) {
        0 | 1 => RequestBody::GoTo {
            target: bad_target(rng),
            speed: rng.random_range(0..60_000),
        },
        2 => {
            // A window reaching beyond the limits. (One overlapping a keep-out box may
            // legitimately be clipped and run, so those are not fuzzed here.)
            let a = pose(rng);
            let b = beyond_limits(rng);
            let window = Window {
                min: PanTilt {
                    pan: a.pan.min(b.pan),
                    tilt: a.tilt.min(b.tilt),
                },
                max: PanTilt {
                    pan: a.pan.max(b.pan),
                    tilt: a.tilt.max(b.tilt),
                },
            };
            RequestBody::StartInspection(InspectionRequest {
                job_id,
                window,
                strategy,
                depth_resolution: 0,
            })
        }
        3 => {
            // An inverted window (max below min on at least one axis).
            let a = pose(rng);
            let w = mdeg(rng.random_range(1.0..10.0));
            let window = if rng.random_bool(0.5) {
                Window {
                    min: PanTilt {
                        pan: a.pan + w,
                        tilt: a.tilt,
                    },
                    max: PanTilt {
                        pan: a.pan,
                        tilt: a.tilt + w,
                    },
                }
            } else {
                Window {
                    min: PanTilt {
                        pan: a.pan,
                        tilt: a.tilt + w,
                    },
                    max: PanTilt {
                        pan: a.pan + w,
                        tilt: a.tilt,
                    },
                }
            };
            RequestBody::StartInspection(InspectionRequest {
                job_id,
                window,
                strategy,
                depth_resolution: 0,
            })
        }
        4 => RequestBody::StartConfirm(ConfirmRequest {
            job_id,
            center: beyond_limits(rng),
            radius: rng.random_range(0..5000),
        }),
        5 => RequestBody::Resume { job_id },
        6 => RequestBody::Abort { job_id },
        _ => RequestBody::GetReport {
            job_id,
            part: [ReportPart::Json, ReportPart::GasImage, ReportPart::RiskMap]
                [rng.random_range(0..3)],
            offset: rng.random(),
        },
    }
}

/// A frame with a valid CRC and header whose payload is no valid request.
fn junk_payload_frame(rng: &mut impl Rng) -> Vec<u8> {
    loop {
        let len = rng.random_range(1..64);
        let payload: Vec<u8> = (0..len).map(|_| rng.random()).collect();
        let raw = RawFrame {
            seq: 0,
            payload: &payload,
            signature: None,
        };
        // Random bytes can spell a real request (postcard is compact); never send one.
        if frame::decode::<Request>(raw).is_ok() {
            continue;
        }
        // The daemon answers junk whose payload starts with a varint with a Nack to that id:
        // keep it clear of the ids this test numbers its requests with, or that Nack would
        // answer a later request (how many requests precede depends on homing's timing).
        if leading_varint(&payload).is_some_and(|id| id < 1 << 16) {
            continue;
        }
        // Frame the bytes by hand: `encode` would wrap them as a postcard byte string.
        let mut raw = vec![frame::PROTOCOL_VERSION, 0, 0];
        raw.extend_from_slice(&payload);
        let crc = frame::FRAME_CRC.checksum(&raw).to_le_bytes();
        raw.extend_from_slice(&crc);
        return cobs(&raw);
    }
}

/// The LEB128 `u32` at the start of `b` (postcard's varint), if it is one.
fn leading_varint(b: &[u8]) -> Option<u32> {
    let mut v: u64 = 0;
    for (i, &byte) in b.iter().take(5).enumerate() {
        v |= u64::from(byte & 0x7f) << (7 * i);
        if byte & 0x80 == 0 {
            return u32::try_from(v).ok();
        }
    }
    None
}

/// COBS-encodes `raw` and appends the delimiter.
fn cobs(raw: &[u8]) -> Vec<u8> {
    let mut out = vec![0u8];
    let mut code_at = 0;
    for &b in raw {
        if b == 0 {
            out[code_at] = (out.len() - code_at) as u8;
            code_at = out.len();
            out.push(0);
            continue;
        }
        out.push(b);
        if out.len() - code_at == 0xFF {
            // A full block of 254 data bytes implies no zero.
            out[code_at] = 0xFF;
            code_at = out.len();
            out.push(0);
        }
    }
    out[code_at] = (out.len() - code_at) as u8;
    out.push(0);
    out
}

fn assert_same_pose(before: &Status, after: &Status, what: &str) {
    let d_pan = (before.pose.pan - after.pose.pan).abs();
    let d_tilt = (before.pose.tilt - after.pose.tilt).abs();
    assert!(
        d_pan <= 20 && d_tilt <= 20,
        "the PTU moved after {what}: {:?} -> {:?}",
        before.pose,
        after.pose
    );
}

#[test]
fn malformed_and_out_of_range_requests_are_refused_and_never_move_the_ptu() {
    let _one = crate::one_at_a_time();
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("a tokio runtime")
        .block_on(malformed_and_out_of_range_requests());
}

async fn malformed_and_out_of_range_requests() {
    let dir = scratch("malformed_requests");
    // A keep-out box at pan 30..40°, tilt -5..5° (people's side of the lab).
    let cfg = dir.join("head.toml");
    std::fs::write(
        &cfg,
        "[[keep_out]]\npan_deg = [30.0, 40.0]\ntilt_deg = [-5.0, 5.0]\n",
    )
    .unwrap();
    let sim = start_sim(&scene("small-lab.toml"), &[], &dir).unwrap();
    let cfg_arg = cfg.to_string_lossy().into_owned();
    let head = start_head(&sim, &dir.join("data"), &["--config", &cfg_arg], &dir).unwrap();
    let io = tokio_serial::SerialStream::open(&tokio_serial::new(&head.planner, 115_200))
        .expect("open the planner PTY");
    let mut link = RawLink {
        io,
        dec: Decoder::new(),
        next_id: 0,
    };
    let mut rng = rand::rngs::StdRng::seed_from_u64(0x00A9_AC4E);

    // Home first, so motion requests are judged on their values, not refused as "not homed".
    // (A daemon that homes on its own may answer Busy; either way we wait for `homed`.)
    let home = link.call(RequestBody::Home).await;
    eprintln!("Home: {home:?}");
    let deadline = Instant::now() + Duration::from_secs(40);
    let mut before = link.status().await;
    while !(before.homed && before.state == apache_protocol::planner::HeadState::Idle) {
        assert!(
            Instant::now() < deadline,
            "homing did not finish: {before:?}\n{}",
            head.proc.log_tail()
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
        before = link.status().await;
    }

    // 1. Line noise: random bytes (with delimiters), truncated and damaged frames, junk
    //    payloads with valid CRCs, a frame of the wrong protocol version.
    for round in 0..40u32 {
        let mut noise: Vec<u8> = (0..rng.random_range(1..300))
            .map(|_| rng.random())
            .collect();
        match round % 4 {
            0 => {}
            1 => noise = junk_payload_frame(&mut rng),
            2 => {
                let mut buf = vec![0u8; MAX_PLANNER_FRAME];
                let req = Request {
                    id: 1,
                    body: RequestBody::Home,
                };
                let n = frame::encode(7, &req, &mut buf).unwrap();
                // Flip a byte inside the frame (CRC failure) or cut it short.
                if rng.random_bool(0.5) {
                    let at = rng.random_range(0..n - 1);
                    buf[at] ^= rng.random_range(1..=255u8);
                    if buf[at] == 0 {
                        buf[at] = 1;
                    }
                    noise = buf[..n].to_vec();
                } else {
                    noise = buf[..rng.random_range(1..n - 1)].to_vec();
                    noise.push(0);
                }
            }
            _ => {
                let mut raw = vec![frame::SIGNED_VERSION + 1, 0, 0, 0x01, 0x03];
                let crc = frame::FRAME_CRC.checksum(&raw).to_le_bytes();
                raw.extend_from_slice(&crc);
                noise = cobs(&raw);
            }
        }
        link.write(&noise).await;
        // Terminate whatever partial frame the noise left, then check the link.
        link.write(&[0]).await;
        link.alive(round).await;
    }
    let after = link.status().await;
    assert_same_pose(&before, &after, "line noise");

    // 2. Out-of-range requests fuzzed from the message types: every one is a Nack.
    for i in 0..150 {
        let body = bad_request(&mut rng);
        let got = link.call(body.clone()).await;
        assert!(
            matches!(got, ResponseBody::Nack { .. }),
            "request {i} {body:?} was not refused: {got:?}"
        );
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    let after = link.status().await;
    assert_same_pose(&before, &after, "out-of-range requests");
    assert_eq!(
        after.job, None,
        "a refused request started a job: {after:?}"
    );
    assert_eq!(after.state, before.state, "{after:?}");
    drop(head);
    drop(sim);
}
