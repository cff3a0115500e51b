use super::*;
use apache_protocol::planner::{nack, LineParams, Strategy, Window, PLANNER_LINK_ID, REPORT_CHUNK};
use tokio::io::DuplexStream;

/// The far end of the link: decodes requests, lets the test answer them.
struct FakeServer {
    io: DuplexStream,
    dec: FrameDecoder<MAX_PLANNER_FRAME>,
    queue: std::collections::VecDeque<Request>,
}

impl FakeServer {
    async fn next(&mut self) -> Request {
        loop {
            if let Some(r) = self.queue.pop_front() {
                return r;
            }
            let mut buf = [0u8; 512];
            let n = self.io.read(&mut buf).await.unwrap();
            assert!(n > 0, "client closed the link");
            for &b in &buf[..n] {
                if let Some(Ok(raw)) = self.dec.push(b) {
                    let (_, req) = frame::decode::<Request>(raw).unwrap();
                    self.queue.push_back(req);
                }
            }
        }
    }

    async fn send(&mut self, msg: &HeadToPlanner) {
        let mut buf = vec![0u8; MAX_PLANNER_FRAME];
        let n = frame::encode(0, msg, &mut buf).unwrap();
        self.io.write_all(&buf[..n]).await.unwrap();
    }

    async fn reply(&mut self, id: u32, body: ResponseBody) {
        self.send(&HeadToPlanner::Response(Response { id, body }))
            .await;
    }
}

fn pair(timeout: Duration) -> (PlannerClient, FakeServer) {
    let (a, b) = tokio::io::duplex(1 << 16);
    let server = FakeServer {
        io: b,
        dec: FrameDecoder::new(),
        queue: Default::default(),
    };
    (PlannerClient::with_timeout(a, timeout), server)
}

fn status(job: Option<u32>) -> Status {
    Status {
        state: HeadState::Idle,
        pose: pan_tilt(1.0, -2.0).unwrap(),
        homed: true,
        faults: 0,
        job,
    }
}

#[tokio::test]
async fn request_and_response_match_by_id() {
    let (client, mut server) = pair(DEFAULT_TIMEOUT);
    let task = tokio::spawn(async move {
        let req = server.next().await;
        assert_eq!(req.body, RequestBody::GetStatus);
        server
            .reply(req.id, ResponseBody::Status(status(Some(4))))
            .await;
        server
    });
    let s = client.status().await.unwrap();
    assert_eq!(s.job, Some(4));
    assert_eq!(s.pose, pan_tilt(1.0, -2.0).unwrap());
    task.await.unwrap();
}

#[tokio::test]
async fn out_of_order_responses_reach_their_callers() {
    let (client, mut server) = pair(DEFAULT_TIMEOUT);
    let client = Arc::new(client);
    let server_task = tokio::spawn(async move {
        let a = server.next().await;
        let b = server.next().await;
        // Answer the second request first.
        for req in [&b, &a] {
            let RequestBody::Ping { nonce } = req.body else {
                panic!("expected ping")
            };
            server.reply(req.id, ResponseBody::Pong { nonce }).await;
        }
        server
    });
    let (c1, c2) = (client.clone(), client.clone());
    let (r1, r2) = tokio::join!(c1.ping(11), c2.ping(22));
    r1.unwrap();
    r2.unwrap();
    server_task.await.unwrap();
    assert_eq!(client.stats().unmatched, 0);
}

#[tokio::test(start_paused = true)]
async fn a_missing_response_times_out_and_a_late_one_is_dropped() {
    let (client, mut server) = pair(Duration::from_millis(200));
    let err = client.home().await.unwrap_err();
    assert!(
        matches!(
            err,
            ClientError::Timeout {
                request: "Home",
                ..
            }
        ),
        "{err}"
    );
    // The late answer is counted, not delivered to the next caller.
    let late = server.next().await;
    server.reply(late.id, ResponseBody::Ok).await;
    let t = tokio::spawn(async move {
        let req = server.next().await;
        server
            .reply(req.id, ResponseBody::Status(status(None)))
            .await;
        server
    });
    assert_eq!(client.status().await.unwrap().job, None);
    let _server = t.await.unwrap();
    assert_eq!(client.stats().unmatched, 1);
}

#[tokio::test]
async fn nack_is_a_typed_error() {
    let (client, mut server) = pair(DEFAULT_TIMEOUT);
    let t = tokio::spawn(async move {
        let req = server.next().await;
        server
            .reply(
                req.id,
                nack(NackCode::OutOfLimits, "pan 200 deg beyond 170"),
            )
            .await;
    });
    let err = client.goto(200.0, 0.0, 0.0).await.unwrap_err();
    match err {
        ClientError::Nack { code, detail } => {
            assert_eq!(code, NackCode::OutOfLimits);
            assert!(detail.contains("beyond"));
        }
        other => panic!("expected a Nack, got {other}"),
    }
    t.await.unwrap();
}

#[tokio::test]
async fn wrong_response_kind_is_unexpected() {
    let (client, mut server) = pair(DEFAULT_TIMEOUT);
    let t = tokio::spawn(async move {
        let req = server.next().await;
        server.reply(req.id, ResponseBody::Ok).await;
    });
    let err = client.status().await.unwrap_err();
    assert!(
        matches!(
            err,
            ClientError::Unexpected {
                request: "GetStatus",
                ..
            }
        ),
        "{err}"
    );
    t.await.unwrap();
}

#[tokio::test]
async fn report_is_reassembled_from_chunks() {
    let (client, mut server) = pair(DEFAULT_TIMEOUT);
    let report: Vec<u8> = (0..1000u32).map(|i| (i * 7 % 251) as u8).collect();
    let expect = report.clone();
    let t = tokio::spawn(async move {
        let mut served = 0;
        while served < report.len() {
            let req = server.next().await;
            let RequestBody::GetReport {
                job_id,
                part,
                offset,
            } = req.body
            else {
                panic!("expected GetReport")
            };
            assert_eq!((job_id, part), (9, ReportPart::GasImage));
            let off = offset as usize;
            let end = (off + REPORT_CHUNK).min(report.len());
            let data = heapless::Vec::from_slice(&report[off..end]).unwrap();
            served = end;
            let body = ResponseBody::ReportChunk {
                job_id,
                part,
                offset,
                total: report.len() as u32,
                data,
            };
            server.reply(req.id, body).await;
        }
    });
    let got = client.fetch_report(9, ReportPart::GasImage).await.unwrap();
    assert_eq!(got, expect);
    t.await.unwrap();
}

#[tokio::test]
async fn report_with_a_wrong_offset_is_rejected() {
    let (client, mut server) = pair(DEFAULT_TIMEOUT);
    let t = tokio::spawn(async move {
        let req = server.next().await;
        let body = ResponseBody::ReportChunk {
            job_id: 1,
            part: ReportPart::Json,
            offset: 5,
            total: 10,
            data: heapless::Vec::from_slice(b"abcde").unwrap(),
        };
        server.reply(req.id, body).await;
    });
    let err = client.fetch_report(1, ReportPart::Json).await.unwrap_err();
    assert!(matches!(err, ClientError::Unexpected { .. }), "{err}");
    t.await.unwrap();
}

#[tokio::test]
async fn garbage_on_the_link_is_skipped() {
    let (client, mut server) = pair(DEFAULT_TIMEOUT);
    let t = tokio::spawn(async move {
        let req = server.next().await;
        // Noise, a lone delimiter, a frame with a flipped bit, then the real answer.
        server
            .io
            .write_all(&[0x13, 0x37, 0xff, 0x00, 0x00])
            .await
            .unwrap();
        let mut buf = vec![0u8; MAX_PLANNER_FRAME];
        let msg = HeadToPlanner::Response(Response {
            id: req.id,
            body: ResponseBody::Ok,
        });
        let n = frame::encode(0, &msg, &mut buf).unwrap();
        let mut bad = buf[..n].to_vec();
        bad[2] ^= 0x40;
        server.io.write_all(&bad).await.unwrap();
        server.io.write_all(&[0x55; 40]).await.unwrap();
        server.io.write_all(&[0x00]).await.unwrap();
        server.reply(req.id, ResponseBody::Ok).await;
        server
    });
    client.stop().await.unwrap();
    let _server = t.await.unwrap();
    assert!(client.stats().bad_frames >= 2, "{:?}", client.stats());
}

#[tokio::test]
async fn events_are_broadcast_and_closing_fails_pending_calls() {
    let (client, mut server) = pair(DEFAULT_TIMEOUT);
    let mut events = client.subscribe();
    let ev = Event::Progress {
        job_id: 3,
        phase: HeadState::GasScan,
        done: 1,
        total: 10,
    };
    server.send(&HeadToPlanner::Event(ev.clone())).await;
    assert_eq!(events.recv().await.unwrap(), ev);
    let t = tokio::spawn(async move {
        let _req = server.next().await;
        drop(server);
    });
    let err = client.status().await.unwrap_err();
    assert!(matches!(err, ClientError::Closed), "{err}");
    t.await.unwrap();
    assert!(!client.is_open());
    assert!(matches!(client.status().await, Err(ClientError::Closed)));
}

#[tokio::test(start_paused = true)]
async fn wait_job_done_polls_until_terminal() {
    let (client, mut server) = pair(DEFAULT_TIMEOUT);
    let t = tokio::spawn(async move {
        let mut polls = 0;
        loop {
            let req = server.next().await;
            match req.body {
                RequestBody::StartInspection(r) => {
                    server
                        .reply(req.id, ResponseBody::JobStarted { job_id: r.job_id })
                        .await
                }
                RequestBody::ListJobs { start } => {
                    polls += 1;
                    let state = if polls < 3 {
                        JobState::Running
                    } else {
                        JobState::Done
                    };
                    // Two pages: the job is on the second.
                    let mut jobs = heapless::Vec::new();
                    let more = start == 0;
                    if start == 0 {
                        for id in 100..108 {
                            let _ = jobs.push(JobSummary {
                                job_id: id,
                                state: JobState::Done,
                                readings: 0,
                                leaks: 0,
                            });
                        }
                    } else {
                        let _ = jobs.push(JobSummary {
                            job_id: 7,
                            state,
                            readings: 42,
                            leaks: 1,
                        });
                    }
                    server
                        .reply(req.id, ResponseBody::Jobs { jobs, more })
                        .await;
                    if state == JobState::Done && start != 0 {
                        return;
                    }
                }
                other => panic!("unexpected {other:?}"),
            }
        }
    });
    let req = InspectionRequest {
        job_id: 7,
        window: Window {
            min: pan_tilt(-5.0, -5.0).unwrap(),
            max: pan_tilt(5.0, 5.0).unwrap(),
        },
        strategy: Strategy::Raster(LineParams {
            spacing: 1000,
            velocity: 10_000,
        }),
        depth_resolution: 0,
    };
    assert_eq!(client.inspect(req).await.unwrap(), 7);
    let done = client
        .wait_job_done(7, Duration::from_secs(1))
        .await
        .unwrap();
    assert_eq!(
        (done.state, done.readings, done.leaks),
        (JobState::Done, 42, 1)
    );
    t.await.unwrap();
}

#[tokio::test]
async fn a_signing_client_signs_and_refuses_unsigned_and_replayed_answers() {
    let key = Key::new([8; 32]);
    let (a, b) = tokio::io::duplex(1 << 16);
    let mut server = FakeServer {
        io: b,
        dec: FrameDecoder::new(),
        queue: Default::default(),
    };
    let client = PlannerClient::with_signing(a, DEFAULT_TIMEOUT, Signing::new(key.clone()));
    let mut daemon = Signer::new(key.clone(), DAEMON_LINK_ID, now_us());
    let mut at_daemon: Verifier<2> = Verifier::new(key.clone(), 0);
    let t = tokio::spawn(async move {
        // The request arrives signed as the planner.
        let mut buf = [0u8; 512];
        let req = loop {
            let n = server.io.read(&mut buf).await.unwrap();
            let got = buf[..n].iter().find_map(|&b| match server.dec.push(b) {
                Some(Ok(raw)) => {
                    assert_eq!(raw.signature.map(|s| s.link_id), Some(PLANNER_LINK_ID));
                    raw.verify(&mut at_daemon).unwrap();
                    Some(frame::decode::<Request>(raw).unwrap().1)
                }
                _ => None,
            });
            if let Some(r) = got {
                break r;
            }
        };
        let msg = HeadToPlanner::Response(Response {
            id: req.id,
            body: ResponseBody::Ok,
        });
        let mut out = vec![0u8; MAX_PLANNER_FRAME];
        // An unsigned answer fails the call.
        let n = frame::encode(0, &msg, &mut out).unwrap();
        server.io.write_all(&out[..n]).await.unwrap();
        let req = server.next().await;
        let msg = HeadToPlanner::Response(Response {
            id: req.id,
            body: ResponseBody::Ok,
        });
        let n = frame::encode_signed(0, &msg, &mut daemon, &mut out).unwrap();
        let good = out[..n].to_vec();
        server.io.write_all(&good).await.unwrap();
        // The same signed answer replayed for the next request is refused.
        let req = server.next().await;
        assert!(req.id > 0);
        server.io.write_all(&good).await.unwrap();
        server
    });
    let err = client.stop().await.unwrap_err();
    assert!(
        matches!(err, ClientError::Unauthenticated(SignError::Unsigned)),
        "{err}"
    );
    client.stop().await.unwrap();
    let c2 = Arc::new(client);
    let c3 = c2.clone();
    let pending = tokio::spawn(async move {
        c3.call_with_timeout(RequestBody::Stop, Duration::from_secs(2))
            .await
    });
    let _server = t.await.unwrap();
    let err = pending.await.unwrap().unwrap_err();
    // The replay answers an older id: dropped, so the call times out.
    assert!(matches!(err, ClientError::Timeout { .. }), "{err}");
    assert_eq!(c2.stats().unauthenticated, 2);
}
