//! Property tests: round trips of every link, decoders that never panic, and recovery of
//! every undamaged frame from a noisy stream.

use apache_protocol::can::{self, CanError, CanFrame, CanMessage, Reassembler, I24_MAX, I24_MIN};
use apache_protocol::frame::{
    self, max_signed_encoded_len, Decoder, FeedResult, FrameDecoder, FrameError, MAX_PLANNER_FRAME,
    MAX_PTU_FRAME,
};
use apache_protocol::line::LineBuffer;
use apache_protocol::lrf::{self, LrfReading, LrfSentence, LrfStatus};
use apache_protocol::planner::{
    truncated, ConfirmRequest, Event, HeadFault, HeadPose, HeadState, HeadToPlanner,
    InspectionRequest, JobState, JobSummary, LineParams, NackCode as PlannerNack, ReportPart,
    Request, RequestBody, Response, ResponseBody, RiskParams, Status, Strategy as ScanStrategy,
    Window, DETAIL_LEN, JOBS_PER_PAGE, REPORT_CHUNK,
};
use apache_protocol::ptu::{
    FaultCode, KeepOut, Limits, NackCode, PanTilt, PtuCommand, PtuReply, PtuState, StateFlags,
};
use apache_protocol::rmld::{self, RmldReading, RmldSentence, RmldStatus, MAX_SUB_READINGS};
use apache_protocol::sign::{Key, SignError, Signer, Verifier};
use proptest::collection::vec;
use proptest::prelude::*;
use serde::{de::DeserializeOwned, Serialize};

// ---------------------------------------------------------------------------------------
// Strategies
// ---------------------------------------------------------------------------------------

fn pan_tilt(r: core::ops::RangeInclusive<i32>) -> impl Strategy<Value = PanTilt> {
    (r.clone(), r).prop_map(|(p, t)| PanTilt::new(p, t))
}

/// PTU commands; `small` keeps every field inside the CAN mapping's 24-bit ranges.
fn ptu_command(small: bool) -> BoxedStrategy<PtuCommand> {
    let ang = if small {
        I24_MIN..=I24_MAX
    } else {
        i32::MIN..=i32::MAX
    };
    let rate = if small {
        0..=can::U24_MAX
    } else {
        0..=u32::MAX
    };
    prop_oneof![
        (
            pan_tilt(ang.clone()),
            rate.clone(),
            rate.clone(),
            any::<bool>()
        )
            .prop_map(|(target, max_vel, max_acc, sync)| PtuCommand::MoveTo {
                target,
                max_vel,
                max_acc,
                sync
            }),
        (pan_tilt(ang.clone()), pan_tilt(ang.clone()), any::<u32>())
            .prop_map(|(from, to, velocity)| PtuCommand::Sweep { from, to, velocity }),
        (pan_tilt(ang.clone()), pan_tilt(ang.clone()), any::<u32>())
            .prop_map(|(from, to, velocity)| PtuCommand::QueueSweep { from, to, velocity }),
        pan_tilt(ang.clone()).prop_map(|p| PtuCommand::Velocity {
            pan: p.pan,
            tilt: p.tilt
        }),
        Just(PtuCommand::Stop),
        Just(PtuCommand::Home),
        (
            pan_tilt(ang.clone()),
            pan_tilt(ang.clone()),
            rate.clone(),
            rate
        )
            .prop_map(
                |(min, max, max_vel, max_acc)| PtuCommand::SetLimits(Limits {
                    min,
                    max,
                    max_vel,
                    max_acc
                })
            ),
        Just(PtuCommand::ClearFault),
        any::<u32>().prop_map(|session| PtuCommand::Heartbeat { session }),
        Just(PtuCommand::GetState),
        any::<u16>().prop_map(|hz| PtuCommand::SetTelemetryRate { hz }),
        (
            any::<u8>(),
            proptest::option::of((pan_tilt(ang.clone()), pan_tilt(ang.clone())))
        )
            .prop_map(|(slot, area)| PtuCommand::SetKeepOut {
                slot,
                area: area.map(|(min, max)| KeepOut { min, max })
            }),
        Just(PtuCommand::EStop),
        Just(PtuCommand::ClearEStop),
    ]
    .boxed()
}

fn ptu_state() -> impl Strategy<Value = PtuState> {
    (
        any::<u32>(),
        pan_tilt(i32::MIN..=i32::MAX),
        pan_tilt(i32::MIN..=i32::MAX),
        any::<u16>(),
        any::<u8>(),
    )
        .prop_map(|(time_us, position, velocity, flags, fault)| PtuState {
            time_us,
            position,
            velocity,
            flags: StateFlags(flags),
            fault: FaultCode::from_u8(fault),
        })
}

fn ptu_reply() -> BoxedStrategy<PtuReply> {
    prop_oneof![
        any::<u16>().prop_map(|seq| PtuReply::Ack { seq }),
        (any::<u16>(), any::<u8>()).prop_map(|(seq, c)| PtuReply::Nack {
            seq,
            code: NackCode::from_u8(c)
        }),
        ptu_state().prop_map(PtuReply::State),
    ]
    .boxed()
}

fn string<const N: usize>() -> impl Strategy<Value = heapless::String<N>> {
    // Multi-byte characters exercise the byte-length bound of heapless strings.
    "\\PC{0,40}".prop_map(|s| truncated::<N>(&s))
}

fn line_params() -> impl Strategy<Value = LineParams> {
    (any::<u32>(), any::<u32>()).prop_map(|(spacing, velocity)| LineParams { spacing, velocity })
}

fn head_state() -> impl Strategy<Value = HeadState> {
    prop_oneof![
        Just(HeadState::Idle),
        Just(HeadState::Homing),
        Just(HeadState::DepthScan),
        Just(HeadState::Planning),
        Just(HeadState::GasScan),
        Just(HeadState::Paused),
        Just(HeadState::Fault),
        Just(HeadState::EStop),
    ]
}

fn report_part() -> impl Strategy<Value = ReportPart> {
    prop_oneof![
        Just(ReportPart::Json),
        Just(ReportPart::GasImage),
        Just(ReportPart::RiskMap)
    ]
}

fn request() -> BoxedStrategy<Request> {
    let any_pt = || pan_tilt(i32::MIN..=i32::MAX);
    let strategy = prop_oneof![
        line_params().prop_map(ScanStrategy::Raster),
        (
            proptest::option::of(line_params()),
            proptest::option::of(line_params()),
            proptest::option::of(line_params()),
            proptest::option::of(any::<u32>()),
            any::<bool>()
        )
            .prop_map(
                |(high, medium, low, margin, adaptive)| ScanStrategy::RiskBased(RiskParams {
                    high,
                    medium,
                    low,
                    margin,
                    adaptive
                })
            ),
    ];
    let inspection = (any::<u32>(), any_pt(), any_pt(), strategy, any::<u32>())
        .prop_map(
            |(job_id, min, max, strategy, depth_resolution)| InspectionRequest {
                job_id,
                window: Window { min, max },
                strategy,
                depth_resolution,
            },
        )
        .boxed();
    let confirm = (any::<u32>(), any_pt(), any::<u32>())
        .prop_map(|(job_id, center, radius)| ConfirmRequest {
            job_id,
            center,
            radius,
        })
        .boxed();
    let body = prop_oneof![
        (any::<u16>(), string::<32>())
            .prop_map(|(version, client)| RequestBody::Hello { version, client }),
        any::<u32>().prop_map(|nonce| RequestBody::Ping { nonce }),
        Just(RequestBody::GetStatus),
        Just(RequestBody::Home),
        (any_pt(), any::<u32>()).prop_map(|(target, speed)| RequestBody::GoTo { target, speed }),
        Just(RequestBody::Stop),
        Just(RequestBody::EStop),
        Just(RequestBody::ClearEStop),
        inspection.clone().prop_map(RequestBody::StartInspection),
        confirm.clone().prop_map(RequestBody::StartConfirm),
        any::<u32>().prop_map(|job_id| RequestBody::Abort { job_id }),
        any::<u32>().prop_map(|job_id| RequestBody::Resume { job_id }),
        (any::<u32>(), report_part(), any::<u32>()).prop_map(|(job_id, part, offset)| {
            RequestBody::GetReport {
                job_id,
                part,
                offset,
            }
        }),
        any::<u32>().prop_map(|start| RequestBody::ListJobs { start }),
        Just(RequestBody::GetLinkStats),
        Just(RequestBody::GetPtuLinkStats),
        (inspection, any::<[i32; 3]>(), any::<i32>()).prop_map(|(request, position_mm, yaw)| {
            RequestBody::StartInspectionAt {
                request,
                head: HeadPose { position_mm, yaw },
            }
        }),
        (confirm, any::<[i32; 3]>(), any::<i32>()).prop_map(|(request, position_mm, yaw)| {
            RequestBody::StartConfirmAt {
                request,
                head: HeadPose { position_mm, yaw },
            }
        }),
    ];
    (any::<u32>(), body)
        .prop_map(|(id, body)| Request { id, body })
        .boxed()
}

fn head_to_planner() -> BoxedStrategy<HeadToPlanner> {
    let any_pt = || pan_tilt(i32::MIN..=i32::MAX);
    let job_state = prop_oneof![
        Just(JobState::Running),
        Just(JobState::Resumable),
        Just(JobState::Done),
        Just(JobState::Aborted),
        Just(JobState::Failed),
    ];
    let summary = (any::<u32>(), job_state, any::<u32>(), any::<u16>()).prop_map(
        |(job_id, state, readings, leaks)| JobSummary {
            job_id,
            state,
            readings,
            leaks,
        },
    );
    let body = prop_oneof![
        (any::<u16>(), any::<u8>(), any::<u32>()).prop_map(
            |(version, ptu_version, capabilities)| ResponseBody::Hello {
                version,
                ptu_version,
                capabilities
            }
        ),
        any::<u32>().prop_map(|nonce| ResponseBody::Pong { nonce }),
        (
            head_state(),
            any_pt(),
            any::<bool>(),
            any::<u32>(),
            proptest::option::of(any::<u32>())
        )
            .prop_map(
                |(state, pose, homed, faults, job)| ResponseBody::Status(Status {
                    state,
                    pose,
                    homed,
                    faults,
                    job
                })
            ),
        Just(ResponseBody::Ok),
        any::<u32>().prop_map(|job_id| ResponseBody::JobStarted { job_id }),
        (
            any::<u32>(),
            report_part(),
            any::<u32>(),
            any::<u32>(),
            vec(any::<u8>(), 0..=REPORT_CHUNK)
        )
            .prop_map(
                |(job_id, part, offset, total, data)| ResponseBody::ReportChunk {
                    job_id,
                    part,
                    offset,
                    total,
                    data: heapless::Vec::from_slice(&data).unwrap(),
                }
            ),
        (vec(summary, 0..=JOBS_PER_PAGE), any::<bool>()).prop_map(|(jobs, more)| {
            ResponseBody::Jobs {
                jobs: heapless::Vec::from_slice(&jobs).unwrap(),
                more,
            }
        }),
        (any::<u8>(), string::<DETAIL_LEN>()).prop_map(|(c, detail)| ResponseBody::Nack {
            code: PlannerNack::from_u8(c),
            detail
        }),
    ];
    let event = prop_oneof![
        (any::<u32>(), head_state(), any::<u32>(), any::<u32>()).prop_map(
            |(job_id, phase, done, total)| Event::Progress {
                job_id,
                phase,
                done,
                total
            }
        ),
        (
            any::<u32>(),
            any::<u32>(),
            any::<u32>(),
            any_pt(),
            any::<i32>()
        )
            .prop_map(
                |(job_id, index, time_ms, pose, ppm_m_x10)| Event::GasReading {
                    job_id,
                    index,
                    time_ms,
                    pose,
                    ppm_m_x10
                }
            ),
        (
            any::<u32>(),
            any_pt(),
            any::<i32>(),
            proptest::option::of(any::<[i32; 3]>())
        )
            .prop_map(
                |(job_id, pose, peak_ppm_m_x10, position_mm)| Event::LeakFound {
                    job_id,
                    pose,
                    peak_ppm_m_x10,
                    position_mm
                }
            ),
        (any::<u8>(), string::<DETAIL_LEN>()).prop_map(|(c, detail)| Event::Fault {
            code: HeadFault::from_u8(c),
            detail
        }),
        (head_state(), head_state()).prop_map(|(from, to)| Event::StateChanged { from, to }),
    ];
    prop_oneof![
        (any::<u32>(), body).prop_map(|(id, body)| HeadToPlanner::Response(Response { id, body })),
        event.prop_map(HeadToPlanner::Event),
    ]
    .boxed()
}

fn lrf_reading() -> impl Strategy<Value = LrfReading> {
    (
        any::<u32>(),
        proptest::option::of(any::<u32>()),
        0..=lrf::MAX_SIGNAL,
        any::<u8>(),
    )
        .prop_map(|(seq, range_mm, signal, status)| LrfReading {
            seq,
            range_mm,
            signal,
            status: LrfStatus(status),
        })
}

fn rmld_reading() -> impl Strategy<Value = RmldReading> {
    (
        any::<u32>(),
        vec(any::<i32>(), 0..=MAX_SUB_READINGS),
        0..=rmld::MAX_REFLECTION,
        any::<u8>(),
    )
        .prop_map(|(seq, v, reflection, status)| RmldReading {
            seq,
            ppm_m: heapless::Vec::from_slice(&v).unwrap(),
            reflection,
            status: RmldStatus(status),
        })
}

// ---------------------------------------------------------------------------------------
// Helpers
// ---------------------------------------------------------------------------------------

fn encoded<T: Serialize>(seq: u16, msg: &T) -> Vec<u8> {
    let mut buf = vec![0u8; 1024];
    let n = frame::encode(seq, msg, &mut buf).unwrap();
    buf.truncate(n);
    buf
}

/// Decodes a stream fed in chunks of the given sizes (cycled), through the `feed` API.
fn decode_chunked<T: DeserializeOwned, const N: usize>(
    stream: &[u8],
    chunks: &[usize],
) -> Vec<Result<(u16, T), FrameError>> {
    let mut dec = FrameDecoder::<N>::new();
    let mut out = Vec::new();
    let mut rest = stream;
    let mut i = 0;
    while !rest.is_empty() {
        let k = chunks
            .get(i % chunks.len().max(1))
            .copied()
            .unwrap_or(1)
            .clamp(1, rest.len());
        i += 1;
        let (mut chunk, tail) = rest.split_at(k);
        rest = tail;
        loop {
            match dec.feed(chunk) {
                FeedResult::Consumed => break,
                FeedResult::Frame { frame, remaining } => {
                    out.push(frame::decode::<T>(frame));
                    chunk = remaining;
                }
                FeedResult::Error { error, remaining } => {
                    out.push(Err(error));
                    chunk = remaining;
                }
            }
        }
    }
    out
}

fn can_round_trip(frames: &[CanFrame]) -> Vec<Result<Option<CanMessage>, CanError>> {
    let mut rx: Reassembler<4> = Reassembler::new();
    frames.iter().map(|f| rx.push(f)).collect()
}

// ---------------------------------------------------------------------------------------
// Properties
// ---------------------------------------------------------------------------------------

proptest! {
    #[test]
    fn ptu_frames_round_trip(
        msgs in vec((any::<u16>(), ptu_command(false)), 1..6),
        replies in vec((any::<u16>(), ptu_reply()), 1..6),
        chunks in vec(1usize..40, 1..8),
    ) {
        let mut stream = Vec::new();
        for (seq, m) in &msgs {
            let f = encoded(*seq, m);
            prop_assert!(f.len() <= MAX_PTU_FRAME);
            stream.extend_from_slice(&f);
        }
        let got = decode_chunked::<PtuCommand, MAX_PTU_FRAME>(&stream, &chunks);
        prop_assert_eq!(got, msgs.into_iter().map(Ok).collect::<Vec<_>>());

        let mut stream = Vec::new();
        for (seq, r) in &replies {
            let f = encoded(*seq, r);
            prop_assert!(f.len() <= MAX_PTU_FRAME);
            stream.extend_from_slice(&f);
        }
        let got = decode_chunked::<PtuReply, MAX_PTU_FRAME>(&stream, &chunks);
        prop_assert_eq!(got, replies.into_iter().map(Ok).collect::<Vec<_>>());
    }

    #[test]
    fn planner_frames_round_trip(
        reqs in vec((any::<u16>(), request()), 1..4),
        msgs in vec((any::<u16>(), head_to_planner()), 1..4),
        chunks in vec(1usize..300, 1..8),
    ) {
        let mut stream = Vec::new();
        for (seq, m) in &reqs {
            let f = encoded(*seq, m);
            prop_assert!(f.len() <= MAX_PLANNER_FRAME);
            stream.extend_from_slice(&f);
        }
        let got = decode_chunked::<Request, MAX_PLANNER_FRAME>(&stream, &chunks);
        prop_assert_eq!(got, reqs.into_iter().map(Ok).collect::<Vec<_>>());

        let mut stream = Vec::new();
        for (seq, m) in &msgs {
            let f = encoded(*seq, m);
            prop_assert!(f.len() <= MAX_PLANNER_FRAME);
            stream.extend_from_slice(&f);
        }
        let got = decode_chunked::<HeadToPlanner, MAX_PLANNER_FRAME>(&stream, &chunks);
        prop_assert_eq!(got, msgs.into_iter().map(Ok).collect::<Vec<_>>());
    }

    /// Any byte stream, fed byte by byte or in chunks, is survived by every decoder.
    #[test]
    fn arbitrary_bytes_never_panic(
        bytes in vec(any::<u8>(), 0..1500),
        chunks in vec(1usize..64, 1..8),
    ) {
        let mut small = FrameDecoder::<16>::new();
        let mut ptu: Decoder<PtuCommand, MAX_PTU_FRAME> = Decoder::new();
        let mut planner: Decoder<HeadToPlanner, MAX_PLANNER_FRAME> = Decoder::new();
        let mut zero = FrameDecoder::<0>::new();
        let mut lines = LineBuffer::<{ rmld::MAX_LINE }>::new();
        for &b in &bytes {
            let _ = small.push(b);
            let _ = ptu.push(b);
            let _ = planner.push(b);
            let _ = zero.push(b);
            if let Some(Ok(line)) = lines.push(b) {
                let _ = LrfSentence::parse(line);
                let _ = RmldSentence::parse(line);
            }
        }
        let _ = decode_chunked::<Request, 64>(&bytes, &chunks);
        let _ = LrfSentence::parse(&bytes);
        let _ = RmldSentence::parse(&bytes);
    }

    /// Arbitrary CAN frames (including out-of-range ids and lengths) never panic the
    /// reassembler, and decoded messages re-encode to the very frames that carried them.
    #[test]
    fn arbitrary_can_frames_never_panic(
        frames in vec((any::<u16>(), 0u8..=10, any::<[u8; 8]>()), 0..60),
        small_ids in any::<bool>(),
    ) {
        let mut rx: Reassembler<3> = Reassembler::new();
        for (id, len, data) in frames {
            let id = if small_ids { id & 0x7FF } else { id };
            let f = CanFrame { id, len, data };
            if let Ok(Some(CanMessage::Unknown { function, node, data })) = rx.push(&f) {
                prop_assert_eq!(CanFrame::make_id(function, node), f.id);
                prop_assert_eq!(&data[..], f.payload());
            }
        }
    }

    /// Frames separated by delimited noise (noise may itself contain 0x00) are all recovered.
    #[test]
    fn frames_survive_delimited_noise(
        items in vec((ptu_command(false), vec(any::<u8>(), 0..80)), 1..10),
        chunks in vec(1usize..50, 1..8),
    ) {
        let mut stream = Vec::new();
        for (i, (cmd, noise)) in items.iter().enumerate() {
            stream.extend_from_slice(noise);
            stream.push(0);
            stream.extend_from_slice(&encoded(i as u16, cmd));
        }
        let got = decode_chunked::<PtuCommand, MAX_PTU_FRAME>(&stream, &chunks);
        let ok: Vec<_> = got.into_iter().filter_map(Result::ok).collect();
        let want: Vec<_> = items.iter().enumerate().map(|(i, (c, _))| (i as u16, *c)).collect();
        prop_assert_eq!(ok, want);
    }

    /// Damaging one frame costs that frame only: it is never decoded as some other message.
    #[test]
    fn damage_costs_only_the_damaged_frame(
        cmds in vec(ptu_command(false), 2..8),
        which in any::<prop::sample::Index>(),
        pos in any::<prop::sample::Index>(),
        flip in 1u8..=255,
    ) {
        let victim = which.index(cmds.len());
        let mut stream = Vec::new();
        for (i, c) in cmds.iter().enumerate() {
            let mut f = encoded(i as u16, c);
            if i == victim {
                let p = pos.index(f.len() - 1); // keep the delimiter
                f[p] ^= flip;
            }
            stream.extend_from_slice(&f);
        }
        let got = decode_chunked::<PtuCommand, MAX_PTU_FRAME>(&stream, &[7]);
        let ok: Vec<_> = got.into_iter().filter_map(Result::ok).collect();
        let want: Vec<_> = cmds
            .iter()
            .enumerate()
            .filter(|(i, _)| *i != victim)
            .map(|(i, c)| (i as u16, *c))
            .collect();
        prop_assert_eq!(ok, want);
    }

    #[test]
    fn can_commands_round_trip(node in 0u8..=127, seq in any::<u16>(), cmd in ptu_command(true)) {
        let frames = can::encode_command(node, seq, &cmd).unwrap();
        prop_assert!(frames.iter().all(|f| f.len <= 8 && f.id <= 0x7FF && f.node() == node));
        let got = can_round_trip(&frames);
        let (last, init) = got.split_last().unwrap();
        prop_assert!(init.iter().all(|r| *r == Ok(None)));
        prop_assert_eq!(last, &Ok(Some(CanMessage::Command { node, seq, command: cmd })));
    }

    #[test]
    fn can_out_of_range_is_refused(node in 0u8..=127, v in prop_oneof![i32::MIN..I24_MIN, I24_MAX + 1..=i32::MAX]) {
        let cmd = PtuCommand::Velocity { pan: 0, tilt: v };
        prop_assert_eq!(can::encode_command(node, 0, &cmd), Err(CanError::OutOfRange));
        prop_assert_eq!(can::encode_command(128, 0, &PtuCommand::Stop), Err(CanError::BadNode));
    }

    #[test]
    fn can_replies_round_trip(node in 0u8..=127, reply in ptu_reply()) {
        let frames = can::encode_reply(node, &reply).unwrap();
        let got = can_round_trip(&frames);
        prop_assert_eq!(got.last().unwrap(), &Ok(Some(CanMessage::Reply { node, reply })));
    }

    /// Sequences from several nodes, interleaved frame by frame, reassemble independently.
    #[test]
    fn can_interleaved_nodes(a in ptu_command(true), b in ptu_reply(), seq in any::<u16>()) {
        let fa = can::encode_command(1, seq, &a).unwrap();
        let fb = can::encode_reply(2, &b).unwrap();
        let mut rx: Reassembler<2> = Reassembler::new();
        let mut got = Vec::new();
        for i in 0..fa.len().max(fb.len()) {
            for f in [fa.get(i), fb.get(i)].into_iter().flatten() {
                if let Some(m) = rx.push(f).unwrap() {
                    got.push(m);
                }
            }
        }
        let want_a = CanMessage::Command { node: 1, seq, command: a };
        prop_assert!(got.contains(&want_a));
        let want_b = CanMessage::Reply { node: 2, reply: b };
        prop_assert!(got.contains(&want_b));
        prop_assert_eq!(got.len(), 2);
    }

    /// Readings with garbage between lines come out of a LineBuffer and parse back equal.
    #[test]
    fn line_protocols_round_trip(
        lrf_r in vec(lrf_reading(), 1..6),
        rmld_r in vec(rmld_reading(), 1..6),
        junk in "[^$]{0,10}",
    ) {
        let mut stream = Vec::new();
        for r in &lrf_r {
            stream.extend_from_slice(junk.as_bytes());
            stream.extend_from_slice(r.format::<{ lrf::MAX_LINE }>().unwrap().as_bytes());
        }
        for r in &rmld_r {
            stream.extend_from_slice(junk.as_bytes());
            stream.extend_from_slice(r.format::<{ rmld::MAX_LINE }>().unwrap().as_bytes());
        }
        let mut lb = LineBuffer::<{ rmld::MAX_LINE }>::new();
        let (mut got_lrf, mut got_rmld) = (Vec::new(), Vec::new());
        for &b in &stream {
            if let Some(line) = lb.push(b) {
                let line = line.unwrap();
                if let Ok(r) = LrfReading::parse(line) {
                    got_lrf.push(r);
                } else {
                    got_rmld.push(RmldReading::parse(line).unwrap());
                }
            }
        }
        prop_assert_eq!(got_lrf, lrf_r);
        prop_assert_eq!(got_rmld, rmld_r);
    }
}

// ---------------------------------------------------------------------------------------
// Size bounds
// ---------------------------------------------------------------------------------------

/// The largest messages (every varint at its widest, every buffer full) fit the constants.
#[test]
fn worst_case_messages_fit_the_max_constants() {
    let big = PanTilt::new(i32::MIN, i32::MIN);
    let ptu: Vec<PtuCommand> = vec![
        PtuCommand::MoveTo {
            target: big,
            max_vel: u32::MAX,
            max_acc: u32::MAX,
            sync: true,
        },
        PtuCommand::Sweep {
            from: big,
            to: big,
            velocity: u32::MAX,
        },
        PtuCommand::SetLimits(Limits {
            min: big,
            max: big,
            max_vel: u32::MAX,
            max_acc: u32::MAX,
        }),
    ];
    let state = PtuState {
        time_us: u32::MAX,
        position: big,
        velocity: big,
        flags: StateFlags(u16::MAX),
        fault: FaultCode::Unknown(255),
    };
    let mut buf = [0u8; MAX_PTU_FRAME];
    for c in &ptu {
        frame::encode(u16::MAX, c, &mut buf).unwrap();
    }
    let n = frame::encode(u16::MAX, &PtuReply::State(state), &mut buf).unwrap();
    assert!(n <= MAX_PTU_FRAME);

    let full_detail = truncated::<DETAIL_LEN>(&"é".repeat(DETAIL_LEN));
    let h2p = [
        HeadToPlanner::Response(Response {
            id: u32::MAX,
            body: ResponseBody::ReportChunk {
                job_id: u32::MAX,
                part: ReportPart::RiskMap,
                offset: u32::MAX,
                total: u32::MAX,
                data: heapless::Vec::from_slice(&[0u8; REPORT_CHUNK]).unwrap(),
            },
        }),
        HeadToPlanner::Response(Response {
            id: u32::MAX,
            body: ResponseBody::Jobs {
                jobs: heapless::Vec::from_slice(
                    &[JobSummary {
                        job_id: u32::MAX,
                        state: JobState::Failed,
                        readings: u32::MAX,
                        leaks: u16::MAX,
                    }; JOBS_PER_PAGE],
                )
                .unwrap(),
                more: true,
            },
        }),
        HeadToPlanner::Response(Response {
            id: u32::MAX,
            body: ResponseBody::Nack {
                code: PlannerNack::Unknown(255),
                detail: full_detail.clone(),
            },
        }),
        HeadToPlanner::Event(Event::Fault {
            code: HeadFault::Unknown(255),
            detail: full_detail,
        }),
    ];
    let mut buf = [0u8; MAX_PLANNER_FRAME];
    for m in &h2p {
        let n = frame::encode(u16::MAX, m, &mut buf).unwrap();
        assert!(n <= MAX_PLANNER_FRAME);
    }
    let hello = Request {
        id: u32::MAX,
        body: RequestBody::Hello {
            version: u16::MAX,
            client: truncated(&"x".repeat(32)),
        },
    };
    frame::encode(u16::MAX, &hello, &mut buf).unwrap();
    // A signed report chunk is the largest planner frame; the constant is tight for it.
    let mut signer = Signer::new(Key::new([1; 32]), 1, u64::MAX - 100);
    for m in &h2p {
        let n = frame::encode_signed(u16::MAX, m, &mut signer, &mut buf).unwrap();
        assert!(n <= MAX_PLANNER_FRAME);
    }
    assert_eq!(
        MAX_PLANNER_FRAME,
        max_signed_encoded_len(
            <HeadToPlanner as postcard::experimental::max_size::MaxSize>::POSTCARD_MAX_SIZE
        )
    );
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Signed planner frames: every frame of a stream round-trips through a verifier, the same
    /// stream again is refused frame by frame (replay), and a frame with any one byte flipped
    /// (CRC fixed up by the attacker) never passes.
    #[test]
    fn signed_frames_round_trip_and_refuse_replays_and_flips(
        reqs in vec((any::<u16>(), request()), 1..4),
        start in 0u64..u64::MAX / 2,
        flip in any::<prop::sample::Index>(),
        bit in 0u8..8,
    ) {
        let key = Key::new([0x5a; 32]);
        let mut signer = Signer::new(key.clone(), 1, start);
        let mut stream = Vec::new();
        let mut frames = Vec::new();
        for (seq, m) in &reqs {
            let mut buf = [0u8; MAX_PLANNER_FRAME];
            let n = frame::encode_signed(*seq, m, &mut signer, &mut buf).unwrap();
            stream.extend_from_slice(&buf[..n]);
            frames.push(buf[..n].to_vec());
        }
        let mut v: Verifier<2> = Verifier::new(key.clone(), start);
        let mut dec: Decoder<Request, MAX_PLANNER_FRAME> = Decoder::new();
        let got: Vec<_> = stream.iter().filter_map(|b| dec.push_verified(*b, &mut v)).collect();
        prop_assert_eq!(got, reqs.iter().cloned().map(Ok).collect::<Vec<_>>());
        let again: Vec<_> = stream.iter().filter_map(|b| dec.push_verified(*b, &mut v)).collect();
        prop_assert_eq!(again.len(), reqs.len());
        for r in again {
            prop_assert!(
                matches!(r, Err(FrameError::Unauthenticated(SignError::Stale { .. }))),
                "{:?}", r
            );
        }
        // Flip one bit of the un-stuffed frame, fix its CRC, stuff it again.
        let mut fd = FrameDecoder::<MAX_PLANNER_FRAME>::new();
        let raw: Vec<u8> = {
            let f = &frames[0];
            let mut out = None;
            for &b in f {
                if let Some(Ok(r)) = fd.push(b) {
                    let [lo, hi] = r.seq.to_le_bytes();
                    let mut v = vec![frame::SIGNED_VERSION, lo, hi];
                    v.extend_from_slice(r.payload);
                    v.extend_from_slice(&r.signature.unwrap().to_bytes());
                    out = Some(v);
                }
            }
            out.unwrap()
        };
        let mut bad = raw.clone();
        let i = flip.index(bad.len());
        bad[i] ^= 1 << bit;
        let crc = frame::FRAME_CRC.checksum(&bad).to_le_bytes();
        bad.extend_from_slice(&crc);
        let mut fresh: Verifier<2> = Verifier::new(key, start);
        if let Ok(r) = frame::RawFrame::parse(&bad) {
            prop_assert!(r.verify(&mut fresh).is_err());
        }
    }
}
