//! Golden byte vectors for every message of every link: encode -> exact bytes -> decode.
//!
//! The expected bytes are literals; a change to any wire format breaks these tests on
//! purpose. On a mismatch the test prints a `GOLDEN` line with the actual bytes.

use core::fmt::Write as _;

use apache_protocol::can::{self, CanFrame, CanMessage, Reassembler};
use apache_protocol::frame::{self, Decoder};
use apache_protocol::lrf::{LrfCommand, LrfReading, LrfSentence, LrfStatus};
use apache_protocol::planner::{
    truncated, ConfirmRequest, Event, HeadFault, HeadPose, HeadState, HeadToPlanner,
    InspectionRequest, JobState, JobSummary, LineParams, LinkCounters, NackCode as PlannerNack,
    ReportPart, Request, RequestBody, Response, ResponseBody, RiskParams, Status, Strategy, Window,
};
use apache_protocol::ptu::{
    FaultCode, KeepOut, Limits, NackCode, PanTilt, PtuCommand, PtuReply, PtuState, StateFlags,
};
use apache_protocol::rmld::{RmldCommand, RmldReading, RmldSentence, RmldStatus};
use serde::{de::DeserializeOwned, Serialize};

/// Space-separated lower-case hex of `bytes`.
fn hex(bytes: &[u8]) -> String {
    let mut s = String::new();
    for (i, b) in bytes.iter().enumerate() {
        if i > 0 {
            s.push(' ');
        }
        write!(s, "{b:02x}").unwrap();
    }
    s
}

/// With `GOLDEN_PRINT` set the checks only print the actual vectors (to regenerate tables).
fn printing() -> bool {
    std::env::var_os("GOLDEN_PRINT").is_some()
}

/// Checks the postcard payload and the complete frame of `msg`, then decodes the frame back.
fn check_frame<T>(name: &str, seq: u16, msg: &T, payload: &str, framed: &str)
where
    T: Serialize + DeserializeOwned + PartialEq + core::fmt::Debug,
{
    let mut buf = [0u8; 512];
    let p = postcard::to_slice(msg, &mut buf).unwrap().to_vec();
    let n = frame::encode(seq, msg, &mut buf).unwrap();
    let f = buf[..n].to_vec();
    if hex(&p) != payload || hex(&f) != framed {
        eprintln!(
            "GOLDEN {name} payload=\"{}\" frame=\"{}\"",
            hex(&p),
            hex(&f)
        );
        if printing() {
            return;
        }
    }
    assert_eq!(hex(&p), payload, "{name}: payload");
    assert_eq!(hex(&f), framed, "{name}: frame");
    let mut dec: Decoder<T, 512> = Decoder::new();
    let out: Vec<_> = f.iter().filter_map(|b| dec.push(*b)).collect();
    assert_eq!(out.len(), 1, "{name}: one frame");
    let (s, m) = out[0].as_ref().unwrap_or_else(|e| panic!("{name}: {e}"));
    assert_eq!((*s, m), (seq, msg), "{name}: decode");
}

/// candump-style rendering of a frame sequence: `ID#DATA` separated by spaces.
fn candump(frames: &[CanFrame]) -> String {
    let mut s = String::new();
    for (i, f) in frames.iter().enumerate() {
        if i > 0 {
            s.push(' ');
        }
        write!(s, "{:03X}#", f.id).unwrap();
        for b in f.payload() {
            write!(s, "{b:02X}").unwrap();
        }
    }
    s
}

fn reassemble(frames: &[CanFrame]) -> CanMessage {
    let mut rx: Reassembler<1> = Reassembler::new();
    let (last, init) = frames.split_last().unwrap();
    for f in init {
        assert_eq!(rx.push(f), Ok(None));
    }
    rx.push(last).unwrap().unwrap()
}

/// Checks CAN `frames` against the golden candump text and that they reassemble to `msg`.
fn check_can(name: &str, frames: &[CanFrame], want: &str, msg: CanMessage) {
    if candump(frames) != want {
        eprintln!("GOLDEN {name} can=\"{}\"", candump(frames));
        if printing() {
            return;
        }
    }
    assert_eq!(candump(frames), want, "{name}");
    assert_eq!(reassemble(frames), msg, "{name}");
}

fn check_can_cmd(name: &str, node: u8, seq: u16, cmd: PtuCommand, want: &str) {
    let frames = can::encode_command(node, seq, &cmd).unwrap();
    let msg = CanMessage::Command {
        node,
        seq,
        command: cmd,
    };
    check_can(name, &frames, want, msg);
}

fn check_can_reply(name: &str, node: u8, reply: PtuReply, want: &str) {
    let frames = can::encode_reply(node, &reply).unwrap();
    check_can(name, &frames, want, CanMessage::Reply { node, reply });
}

// ---------------------------------------------------------------------------------------
// PTU link
// ---------------------------------------------------------------------------------------

fn limits() -> Limits {
    Limits {
        min: PanTilt::new(-170_000, -60_000),
        max: PanTilt::new(170_000, 60_000),
        max_vel: 60_000,
        max_acc: 120_000,
    }
}

fn state() -> PtuState {
    PtuState {
        time_us: 123_456_789,
        position: PanTilt::new(-12_345, 6_789),
        velocity: PanTilt::new(10_000, -250),
        flags: StateFlags(StateFlags::HOMED | StateFlags::MOVING | StateFlags::IN_SEGMENT),
        fault: FaultCode::None,
    }
}

fn ptu_commands() -> Vec<(&'static str, PtuCommand)> {
    vec![
        (
            "move_to",
            PtuCommand::MoveTo {
                target: PanTilt::new(25_000, -12_500),
                max_vel: 30_000,
                max_acc: 90_000,
                sync: true,
            },
        ),
        (
            "sweep",
            PtuCommand::Sweep {
                from: PanTilt::new(-25_000, 5_000),
                to: PanTilt::new(25_000, 5_000),
                velocity: 20_000,
            },
        ),
        (
            "velocity",
            PtuCommand::Velocity {
                pan: -5_000,
                tilt: 1_000,
            },
        ),
        ("stop", PtuCommand::Stop),
        ("home", PtuCommand::Home),
        ("set_limits", PtuCommand::SetLimits(limits())),
        ("clear_fault", PtuCommand::ClearFault),
        (
            "heartbeat",
            PtuCommand::Heartbeat {
                session: 0xDEAD_BEEF,
            },
        ),
        ("get_state", PtuCommand::GetState),
        (
            "set_telemetry_rate",
            PtuCommand::SetTelemetryRate { hz: 50 },
        ),
        (
            "set_keep_out",
            PtuCommand::SetKeepOut {
                slot: 2,
                area: Some(KeepOut {
                    min: PanTilt::new(-30_000, -10_000),
                    max: PanTilt::new(-20_000, 15_000),
                }),
            },
        ),
        (
            "clear_keep_out",
            PtuCommand::SetKeepOut {
                slot: 3,
                area: None,
            },
        ),
        ("estop", PtuCommand::EStop),
        ("clear_estop", PtuCommand::ClearEStop),
        (
            "queue_sweep",
            PtuCommand::QueueSweep {
                from: PanTilt::new(-25_000, 5_000),
                to: PanTilt::new(25_000, 5_000),
                velocity: 20_000,
            },
        ),
    ]
}

fn ptu_replies() -> Vec<(&'static str, PtuReply)> {
    vec![
        ("ack", PtuReply::Ack { seq: 0x0102 }),
        (
            "nack",
            PtuReply::Nack {
                seq: 7,
                code: NackCode::NotHomed,
            },
        ),
        (
            "nack_unknown",
            PtuReply::Nack {
                seq: 8,
                code: NackCode::Unknown(0xEE),
            },
        ),
        (
            "nack_estop",
            PtuReply::Nack {
                seq: 9,
                code: NackCode::EStopLatched,
            },
        ),
        (
            "nack_unauthenticated",
            PtuReply::Nack {
                seq: 10,
                code: NackCode::Unauthenticated,
            },
        ),
        ("state", PtuReply::State(state())),
        (
            "state_fault",
            PtuReply::State(PtuState {
                flags: StateFlags(StateFlags::FAULT | StateFlags::ESTOP | StateFlags::WATCHDOG),
                fault: FaultCode::EStop,
                ..state()
            }),
        ),
    ]
}

const PTU_COMMAND_GOLDEN: &[(&str, &str, &str)] = &[
    // (name, postcard payload, frame with seq = 0x0201)
    (
        "move_to",
        "00 d0 86 03 a7 c3 01 b0 ea 01 90 bf 05 01",
        "04 01 01 02 12 d0 86 03 a7 c3 01 b0 ea 01 90 bf 05 01 8c 48 c3 22 00",
    ),
    (
        "sweep",
        "01 cf 86 03 90 4e d0 86 03 90 4e a0 9c 01",
        "16 01 01 02 01 cf 86 03 90 4e d0 86 03 90 4e a0 9c 01 f8 1d d5 9c 00",
    ),
    (
        "velocity",
        "02 8f 4e d0 0f",
        "0d 01 01 02 02 8f 4e d0 0f 01 f8 4e e6 00",
    ),
    ("stop", "03", "09 01 01 02 03 76 e1 05 33 00"),
    ("home", "04", "09 01 01 02 04 d5 74 61 ad 00"),
    (
        "set_limits",
        "05 9f e0 14 bf a9 07 a0 e0 14 c0 a9 07 e0 d4 03 c0 a9 07",
        "1b 01 01 02 05 9f e0 14 bf a9 07 a0 e0 14 c0 a9 07 e0 d4 03 c0 a9 07 a9 3f a3 a3 00",
    ),
    ("clear_fault", "06", "09 01 01 02 06 f9 15 6f 43 00"),
    (
        "heartbeat",
        "07 ef fd b6 f5 0d",
        "0e 01 01 02 07 ef fd b6 f5 0d 71 54 63 bf 00",
    ),
    ("get_state", "08", "09 01 01 02 08 fe 38 d7 a4 00"),
    (
        "set_telemetry_rate",
        "09 32",
        "0a 01 01 02 09 32 6f 87 6f 59 00",
    ),
    (
        "set_keep_out",
        "0a 02 01 df d4 03 9f 9c 01 bf b8 02 b0 ea 01",
        "17 01 01 02 0a 02 01 df d4 03 9f 9c 01 bf b8 02 b0 ea 01 ee a5 bf 15 00",
    ),
    (
        "clear_keep_out",
        "0a 03 00",
        "06 01 01 02 0a 03 05 28 45 4d cb 00",
    ),
    ("estop", "0b", "09 01 01 02 0b 44 69 de 3d 00"),
    ("clear_estop", "0c", "09 01 01 02 0c e7 fc ba a3 00"),
    (
        "queue_sweep",
        "0d cf 86 03 90 4e d0 86 03 90 4e a0 9c 01",
        "16 01 01 02 0d cf 86 03 90 4e d0 86 03 90 4e a0 9c 01 d5 8c 20 b6 00",
    ),
];

const PTU_REPLY_GOLDEN: &[(&str, &str, &str)] = &[
    // (name, postcard payload, frame with seq = 0xFFFF)
    ("ack", "00 82 02", "04 01 ff ff 07 82 02 9e 28 44 89 00"),
    ("nack", "01 07 02", "0b 01 ff ff 01 07 02 a7 2e 72 ce 00"),
    (
        "nack_unknown",
        "01 08 ee",
        "0b 01 ff ff 01 08 ee 3b 9c 56 e0 00",
    ),
    (
        "nack_estop",
        "01 09 07",
        "0b 01 ff ff 01 09 07 a6 f7 9b 20 00",
    ),
    (
        "nack_unauthenticated",
        "01 0a 0a",
        "0b 01 ff ff 01 0a 0a d8 d8 07 75 00",
    ),
    (
        "state",
        "02 95 9a ef 3a f1 c0 01 8a 6a a0 9c 01 f3 03 83 02 00",
        "15 01 ff ff 02 95 9a ef 3a f1 c0 01 8a 6a a0 9c 01 f3 03 83 02 05 d3 e9 79 7f 00",
    ),
    (
        "state_fault",
        "02 95 9a ef 3a f1 c0 01 8a 6a a0 9c 01 f3 03 70 07",
        "19 01 ff ff 02 95 9a ef 3a f1 c0 01 8a 6a a0 9c 01 f3 03 70 07 9b 5e 75 53 00",
    ),
];

fn lookup<'a>(table: &'a [(&str, &str, &str)], name: &str) -> (&'a str, &'a str) {
    let row = table
        .iter()
        .find(|r| r.0 == name)
        .unwrap_or_else(|| panic!("no golden row {name}"));
    (row.1, row.2)
}

/// Checks every named message against its row of a golden `table`, framed with `seq`.
fn check_table<T>(table: &[(&str, &str, &str)], seq: u16, msgs: &[(&'static str, T)])
where
    T: Serialize + DeserializeOwned + PartialEq + core::fmt::Debug,
{
    for (name, msg) in msgs {
        let (p, f) = lookup(table, name);
        check_frame(name, seq, msg, p, f);
    }
}

#[test]
fn ptu_commands_golden() {
    let cmds = ptu_commands();
    assert_eq!(cmds.len(), PTU_COMMAND_GOLDEN.len());
    check_table(PTU_COMMAND_GOLDEN, 0x0201, &cmds);
}

#[test]
fn ptu_replies_golden() {
    check_table(PTU_REPLY_GOLDEN, 0xFFFF, &ptu_replies());
}

// ---------------------------------------------------------------------------------------
// Planner link
// ---------------------------------------------------------------------------------------

fn line(spacing: u32, velocity: u32) -> LineParams {
    LineParams { spacing, velocity }
}

fn requests() -> Vec<(&'static str, Request)> {
    let window = Window {
        min: PanTilt::new(-25_000, -25_000),
        max: PanTilt::new(25_000, 25_000),
    };
    let bodies = vec![
        (
            "hello",
            RequestBody::Hello {
                version: 1,
                client: truncated("planner"),
            },
        ),
        ("ping", RequestBody::Ping { nonce: 0xDEAD_BEEF }),
        ("get_status", RequestBody::GetStatus),
        ("home", RequestBody::Home),
        (
            "go_to",
            RequestBody::GoTo {
                target: PanTilt::new(1_000, -2_000),
                speed: 15_000,
            },
        ),
        ("stop", RequestBody::Stop),
        ("estop", RequestBody::EStop),
        ("clear_estop", RequestBody::ClearEStop),
        (
            "start_raster",
            RequestBody::StartInspection(InspectionRequest {
                job_id: 3,
                window,
                strategy: Strategy::Raster(line(1_000, 10_000)),
                depth_resolution: 500,
            }),
        ),
        (
            "start_risk",
            RequestBody::StartInspection(InspectionRequest {
                job_id: 4,
                window,
                strategy: Strategy::RiskBased(RiskParams {
                    high: Some(line(500, 5_000)),
                    medium: None,
                    low: Some(line(4_000, 30_000)),
                    margin: Some(1_500),
                    adaptive: true,
                }),
                depth_resolution: 250,
            }),
        ),
        (
            "start_confirm",
            RequestBody::StartConfirm(ConfirmRequest {
                job_id: 4,
                center: PanTilt::new(3_000, -1_000),
                radius: 2_000,
            }),
        ),
        ("abort", RequestBody::Abort { job_id: 4 }),
        ("resume", RequestBody::Resume { job_id: 4 }),
        (
            "get_report",
            RequestBody::GetReport {
                job_id: 4,
                part: ReportPart::GasImage,
                offset: 384,
            },
        ),
        ("list_jobs", RequestBody::ListJobs { start: 0 }),
        ("get_link_stats", RequestBody::GetLinkStats),
        ("get_ptu_link_stats", RequestBody::GetPtuLinkStats),
        (
            "start_inspection_at",
            RequestBody::StartInspectionAt {
                request: InspectionRequest {
                    job_id: 5,
                    window,
                    strategy: Strategy::Raster(line(1_000, 10_000)),
                    depth_resolution: 0,
                },
                head: HeadPose {
                    position_mm: [2_500, -2_000, 1_000],
                    yaw: 40_000,
                },
            },
        ),
        (
            "start_confirm_at",
            RequestBody::StartConfirmAt {
                request: ConfirmRequest {
                    job_id: 6,
                    center: PanTilt::new(3_000, -1_000),
                    radius: 2_000,
                },
                head: HeadPose {
                    position_mm: [2_500, -2_000, 1_000],
                    yaw: 40_000,
                },
            },
        ),
    ];
    bodies
        .into_iter()
        .enumerate()
        .map(|(i, (n, body))| {
            (
                n,
                Request {
                    id: 100 + i as u32,
                    body,
                },
            )
        })
        .collect()
}

fn head_to_planner() -> Vec<(&'static str, HeadToPlanner)> {
    let resp = |id, body| HeadToPlanner::Response(Response { id, body });
    let status = Status {
        state: HeadState::GasScan,
        pose: PanTilt::new(-1_500, 2_500),
        homed: true,
        faults: HeadFault::RmldLost.bit(),
        job: Some(4),
    };
    vec![
        (
            "r_hello",
            resp(
                100,
                ResponseBody::Hello {
                    version: 1,
                    ptu_version: 1,
                    capabilities: 0b1111,
                },
            ),
        ),
        (
            "r_pong",
            resp(101, ResponseBody::Pong { nonce: 0xDEAD_BEEF }),
        ),
        ("r_status", resp(102, ResponseBody::Status(status))),
        ("r_ok", resp(103, ResponseBody::Ok)),
        (
            "r_job_started",
            resp(108, ResponseBody::JobStarted { job_id: 3 }),
        ),
        (
            "r_report_chunk",
            resp(
                113,
                ResponseBody::ReportChunk {
                    job_id: 4,
                    part: ReportPart::Json,
                    offset: 0,
                    total: 5,
                    data: heapless::Vec::from_slice(b"{\"a\"}").unwrap(),
                },
            ),
        ),
        (
            "r_jobs",
            resp(
                114,
                ResponseBody::Jobs {
                    jobs: heapless::Vec::from_slice(&[
                        JobSummary {
                            job_id: 3,
                            state: JobState::Done,
                            readings: 1_200,
                            leaks: 2,
                        },
                        JobSummary {
                            job_id: 4,
                            state: JobState::Running,
                            readings: 17,
                            leaks: 0,
                        },
                    ])
                    .unwrap(),
                    more: false,
                },
            ),
        ),
        (
            "r_jobs_incomplete",
            resp(
                115,
                ResponseBody::Jobs {
                    jobs: heapless::Vec::from_slice(&[JobSummary {
                        job_id: 5,
                        state: JobState::Incomplete,
                        readings: 27,
                        leaks: 0,
                    }])
                    .unwrap(),
                    more: false,
                },
            ),
        ),
        (
            "r_nack",
            resp(
                105,
                ResponseBody::Nack {
                    code: PlannerNack::Busy,
                    detail: truncated("job 4 running"),
                },
            ),
        ),
        (
            "r_nack_unauthenticated",
            resp(
                106,
                ResponseBody::Nack {
                    code: PlannerNack::Unauthenticated,
                    detail: truncated("bad signature"),
                },
            ),
        ),
        (
            "r_nack_corrupted",
            resp(
                107,
                ResponseBody::Nack {
                    code: PlannerNack::Corrupted,
                    detail: truncated(""),
                },
            ),
        ),
        (
            "r_link_stats",
            resp(
                108,
                ResponseBody::LinkStats(LinkCounters {
                    signed: true,
                    accepted: 300,
                    unsigned: 1,
                    bad_tag: 2,
                    replayed: 3,
                    refused_other: 4,
                    bad_crc: 5,
                    bad_frames: 6,
                }),
            ),
        ),
        (
            "r_ptu_link_stats",
            resp(
                109,
                ResponseBody::PtuLinkStats(LinkCounters {
                    signed: true,
                    accepted: 70_000,
                    unsigned: 7,
                    bad_tag: 8,
                    replayed: 9,
                    refused_other: 0,
                    bad_crc: 1,
                    bad_frames: 2,
                }),
            ),
        ),
        (
            "e_progress",
            HeadToPlanner::Event(Event::Progress {
                job_id: 4,
                phase: HeadState::DepthScan,
                done: 10,
                total: 200,
            }),
        ),
        (
            "e_gas_reading",
            HeadToPlanner::Event(Event::GasReading {
                job_id: 4,
                index: 77,
                time_ms: 12_345,
                pose: PanTilt::new(2_000, -3_000),
                ppm_m_x10: 1_234,
            }),
        ),
        (
            "e_leak_found",
            HeadToPlanner::Event(Event::LeakFound {
                job_id: 4,
                pose: PanTilt::new(4_000, 1_000),
                peak_ppm_m_x10: 25_007,
                position_mm: Some([3_400, -800, 550]),
            }),
        ),
        (
            "e_fault",
            HeadToPlanner::Event(Event::Fault {
                code: HeadFault::PtuLost,
                detail: truncated("no state for 500 ms"),
            }),
        ),
        (
            "e_state_changed",
            HeadToPlanner::Event(Event::StateChanged {
                from: HeadState::Idle,
                to: HeadState::Homing,
            }),
        ),
    ]
}

const REQUEST_GOLDEN: &[(&str, &str, &str)] = &[
    // (name, postcard payload, frame with seq = 1)
    ("hello", "64 00 01 07 70 6c 61 6e 6e 65 72", "03 01 01 02 64 0e 01 07 70 6c 61 6e 6e 65 72 cb 11 ac 64 00"),
    ("ping", "65 01 ef fd b6 f5 0d", "03 01 01 0c 65 01 ef fd b6 f5 0d 7f d2 c0 01 00"),
    ("get_status", "66 02", "03 01 01 07 66 02 c5 14 57 9e 00"),
    ("home", "67 03", "03 01 01 07 67 03 12 15 4b f0 00"),
    ("go_to", "68 04 d0 0f 9f 1f 98 75", "03 01 01 0d 68 04 d0 0f 9f 1f 98 75 ef 81 4a 49 00"),
    ("stop", "69 05", "03 01 01 07 69 05 a9 9d ab 87 00"),
    ("estop", "6a 06", "03 01 01 07 6a 06 d0 9f 8f 35 00"),
    ("clear_estop", "6b 07", "03 01 01 07 6b 07 07 9e 93 5b 00"),
    ("start_raster", "6c 08 03 cf 86 03 cf 86 03 d0 86 03 d0 86 03 00 e8 07 90 4e f4 03", "03 01 01 10 6c 08 03 cf 86 03 cf 86 03 d0 86 03 d0 86 03 0b e8 07 90 4e f4 03 14 5b f4 76 00"),
    ("start_risk", "6d 08 04 cf 86 03 cf 86 03 d0 86 03 d0 86 03 01 01 f4 03 88 27 00 01 a0 1f b0 ea 01 01 dc 0b 01 fa 01", "03 01 01 16 6d 08 04 cf 86 03 cf 86 03 d0 86 03 d0 86 03 01 01 f4 03 88 27 11 01 a0 1f b0 ea 01 01 dc 0b 01 fa 01 86 69 49 1a 00"),
    ("start_confirm", "6e 09 04 f0 2e cf 0f d0 0f", "03 01 01 0e 6e 09 04 f0 2e cf 0f d0 0f 51 d9 c9 01 00"),
    ("abort", "6f 0a 04", "03 01 01 08 6f 0a 04 38 fb f7 f9 00"),
    ("resume", "70 0b 04", "03 01 01 08 70 0b 04 34 2e 96 f7 00"),
    ("get_report", "71 0c 04 01 80 03", "03 01 01 0b 71 0c 04 01 80 03 87 07 7c 14 00"),
    ("list_jobs", "72 0d 00", "03 01 01 03 72 0d 05 c5 99 25 a5 00"),
    ("get_link_stats", "73 0e", "03 01 01 07 73 0e fa be 54 a0 00"),
    ("get_ptu_link_stats", "74 0f", "03 01 01 07 74 0f ab 18 12 98 00"),
    // Appended variant 16: every row above decodes as before.
    ("start_inspection_at", "75 10 05 cf 86 03 cf 86 03 d0 86 03 d0 86 03 00 e8 07 90 4e 00 88 27 9f 1f d0 0f 80 f1 04", "03 01 01 10 75 10 05 cf 86 03 cf 86 03 d0 86 03 d0 86 03 05 e8 07 90 4e 0e 88 27 9f 1f d0 0f 80 f1 04 b8 9b bf c2 00"),
    // Appended variant 17: the confirm request's bytes, then the head pose's.
    ("start_confirm_at", "76 11 06 f0 2e cf 0f d0 0f 88 27 9f 1f d0 0f 80 f1 04", "03 01 01 17 76 11 06 f0 2e cf 0f d0 0f 88 27 9f 1f d0 0f 80 f1 04 2c 3b ef b8 00"),
];

const HEAD_TO_PLANNER_GOLDEN: &[(&str, &str, &str)] = &[
    // (name, postcard payload, frame with seq = 0x1234)
    ("r_hello", "00 64 00 01 01 0f", "04 01 34 12 02 64 08 01 01 0f e7 47 60 e4 00"),
    ("r_pong", "00 65 01 ef fd b6 f5 0d", "04 01 34 12 0c 65 01 ef fd b6 f5 0d ed e3 d4 53 00"),
    ("r_status", "00 66 02 04 b7 17 88 27 01 04 01 04", "04 01 34 12 10 66 02 04 b7 17 88 27 01 04 01 04 c5 ff fa b7 00"),
    ("r_ok", "00 67 03", "04 01 34 12 07 67 03 8e 5f 9a 67 00"),
    ("r_job_started", "00 6c 04 03", "04 01 34 12 08 6c 04 03 69 f3 78 02 00"),
    ("r_report_chunk", "00 71 05 04 00 00 05 05 7b 22 61 22 7d", "04 01 34 12 04 71 05 04 01 0c 05 05 7b 22 61 22 7d dd c5 58 02 00"),
    ("r_jobs", "00 72 06 02 03 02 b0 09 02 04 00 11 00 00", "04 01 34 12 0a 72 06 02 03 02 b0 09 02 04 02 11 01 05 d7 06 7e c9 00"),
    ("r_jobs_incomplete", "00 73 06 01 05 05 1b 00 00", "04 01 34 12 07 73 06 01 05 05 1b 01 05 74 a0 86 3e 00"),
    ("r_nack", "00 69 07 01 0d 6a 6f 62 20 34 20 72 75 6e 6e 69 6e 67", "04 01 34 12 16 69 07 01 0d 6a 6f 62 20 34 20 72 75 6e 6e 69 6e 67 3d 2d 3d fd 00"),
    ("r_nack_unauthenticated", "00 6a 07 08 0d 62 61 64 20 73 69 67 6e 61 74 75 72 65", "04 01 34 12 16 6a 07 08 0d 62 61 64 20 73 69 67 6e 61 74 75 72 65 90 1b 35 f3 00"),
    ("r_nack_corrupted", "00 6b 07 09 00", "04 01 34 12 04 6b 07 09 05 e8 20 10 83 00"),
    ("r_link_stats", "00 6c 08 01 ac 02 01 02 03 04 05 06", "04 01 34 12 10 6c 08 01 ac 02 01 02 03 04 05 06 14 65 22 0c 00"),
    ("r_ptu_link_stats", "00 6d 09 01 f0 a2 04 07 08 09 00 01 02", "04 01 34 12 0a 6d 09 01 f0 a2 04 07 08 09 07 01 02 0c bd 1f 8c 00"),
    ("e_progress", "01 00 04 02 0a c8 01", "05 01 34 12 01 0a 04 02 0a c8 01 39 29 46 c1 00"),
    ("e_gas_reading", "01 01 04 4d b9 60 a0 1f ef 2e a4 13", "14 01 34 12 01 01 04 4d b9 60 a0 1f ef 2e a4 13 d7 45 ad 3f 00"),
    ("e_leak_found", "01 02 04 c0 3e d0 0f de 86 03 01 90 35 bf 0c cc 08", "19 01 34 12 01 02 04 c0 3e d0 0f de 86 03 01 90 35 bf 0c cc 08 4c 38 57 ca 00"),
    ("e_fault", "01 03 01 13 6e 6f 20 73 74 61 74 65 20 66 6f 72 20 35 30 30 20 6d 73", "1f 01 34 12 01 03 01 13 6e 6f 20 73 74 61 74 65 20 66 6f 72 20 35 30 30 20 6d 73 73 1c 45 32 00"),
    ("e_state_changed", "01 04 00 01", "06 01 34 12 01 04 06 01 bc aa 62 76 00"),
];

#[test]
fn planner_requests_golden() {
    let reqs = requests();
    assert_eq!(reqs.len(), REQUEST_GOLDEN.len());
    check_table(REQUEST_GOLDEN, 1, &reqs);
}

#[test]
fn planner_head_to_planner_golden() {
    let msgs = head_to_planner();
    assert_eq!(msgs.len(), HEAD_TO_PLANNER_GOLDEN.len());
    check_table(HEAD_TO_PLANNER_GOLDEN, 0x1234, &msgs);
}

// ---------------------------------------------------------------------------------------
// CAN mapping
// ---------------------------------------------------------------------------------------

const CAN_COMMAND_GOLDEN: &[(&str, &str)] = &[
    // (name, frames for node 5, seq 0x0201)
    ("move_to", "105#0102A861002CCFFF 185#01307500905F0101"),
    (
        "sweep",
        "205#0102589EFF881300 285#01A86100881300 305#01204E0000",
    ),
    ("velocity", "385#010278ECFFE80300"),
    ("stop", "085#0102"),
    ("home", "585#010201"),
    (
        "set_limits",
        "405#0102F067FDA015FF 485#0110980260EA00 505#0160EA00C0D401",
    ),
    ("clear_fault", "585#010202"),
    ("heartbeat", "585#010203EFBEADDE"),
    ("get_state", "585#010204"),
    ("set_telemetry_rate", "585#0102053200"),
    (
        "set_keep_out",
        "585#0102070201 485#01D08AFFF0D8FF 485#01E0B1FF983A00",
    ),
    ("clear_keep_out", "585#0102070300"),
    ("estop", "085#010201"),
    ("clear_estop", "585#010206"),
    (
        "queue_sweep",
        "205#0102589EFF881300 285#01A86100881300 305#01204E000001",
    ),
];

const CAN_REPLY_GOLDEN: &[(&str, &str)] = &[
    // (name, frames from node 5)
    ("ack", "605#0201"),
    ("nack", "605#070002"),
    ("nack_unknown", "605#0800EE"),
    ("nack_estop", "605#090007"),
    ("nack_unauthenticated", "605#0A000A"),
    (
        "state",
        "685#15CD5B07030100 705#C7CFFFFF851A0000 785#1027000006FFFFFF",
    ),
    (
        "state_fault",
        "685#15CD5B07700007 705#C7CFFFFF851A0000 785#1027000006FFFFFF",
    ),
];

fn lookup2<'a>(table: &'a [(&str, &str)], name: &str) -> &'a str {
    table
        .iter()
        .find(|r| r.0 == name)
        .unwrap_or_else(|| panic!("no golden row {name}"))
        .1
}

#[test]
fn can_commands_golden() {
    for (name, cmd) in ptu_commands() {
        check_can_cmd(name, 5, 0x0201, cmd, lookup2(CAN_COMMAND_GOLDEN, name));
    }
}

#[test]
fn can_replies_golden() {
    for (name, r) in ptu_replies() {
        check_can_reply(name, 5, r, lookup2(CAN_REPLY_GOLDEN, name));
    }
}

#[test]
fn can_unknown_function_round_trips() {
    let mut rx: Reassembler<1> = Reassembler::new();
    for (id, data) in [
        (0x005u16, &[1u8, 2, 3][..]),
        (0x07F, &[]),
        (0x585, &[9, 9, 9]),
    ] {
        let f = CanFrame::from_parts(id, data).unwrap();
        let msg = rx.push(&f).unwrap().unwrap();
        let CanMessage::Unknown {
            function,
            node,
            data: d,
        } = msg
        else {
            panic!("{id:03X}: expected Unknown, got {msg:?}");
        };
        assert_eq!(
            CanFrame::from_parts(CanFrame::make_id(function, node), &d),
            Some(f)
        );
    }
}

// ---------------------------------------------------------------------------------------
// Device line protocols
// ---------------------------------------------------------------------------------------

#[test]
fn lrf_golden() {
    let cases: Vec<(LrfSentence, &str)> = vec![
        (
            LrfSentence::Command(LrfCommand::Continuous),
            "$LRF,C*37\r\n",
        ),
        (LrfSentence::Command(LrfCommand::Stop), "$LRF,S*27\r\n"),
        (LrfSentence::Command(LrfCommand::Single), "$LRF,D*30\r\n"),
        (
            LrfSentence::Reading(LrfReading {
                seq: 42,
                range_mm: Some(4_012),
                signal: 812,
                status: LrfStatus(0),
            }),
            "$LRF,42,4012,812,00*62\r\n",
        ),
        (
            LrfSentence::Reading(LrfReading {
                seq: 43,
                range_mm: None,
                signal: 0,
                status: LrfStatus(LrfStatus::NO_RETURN),
            }),
            "$LRF,43,,0,01*6E\r\n",
        ),
        (
            LrfSentence::Reading(LrfReading {
                seq: 44,
                range_mm: Some(55_000),
                signal: 3,
                status: LrfStatus(LrfStatus::WEAK | LrfStatus::FAULT),
            }),
            "$LRF,44,55000,3,06*5D\r\n",
        ),
    ];
    for (s, want) in cases {
        let got = s.format::<64>().unwrap();
        assert_eq!(got.as_str(), want);
        assert_eq!(LrfSentence::parse(want.as_bytes()), Ok(s));
        assert_eq!(LrfSentence::parse(want.trim_end().as_bytes()), Ok(s));
    }
}

#[test]
fn rmld_golden() {
    let vals = |v: &[i32]| heapless::Vec::from_slice(v).unwrap();
    let cases: Vec<(RmldSentence, &str)> = vec![
        (
            RmldSentence::Command(RmldCommand::Start),
            "$RMLD,START*7B\r\n",
        ),
        (
            RmldSentence::Command(RmldCommand::Stop),
            "$RMLD,STOP*23\r\n",
        ),
        (
            RmldSentence::Command(RmldCommand::Read),
            "$RMLD,READ*29\r\n",
        ),
        (
            RmldSentence::Reading(RmldReading {
                seq: 7,
                ppm_m: vals(&[125]),
                reflection: 63,
                status: RmldStatus(0),
            }),
            "$RMLD,7,12.5,63,00*3D\r\n",
        ),
        (
            RmldSentence::Reading(RmldReading {
                seq: 8,
                ppm_m: vals(&[121, 130, 2_507, 2_402, 150]),
                reflection: 60,
                status: RmldStatus(0),
            }),
            "$RMLD,8,12.1;13.0;250.7;240.2;15.0,60,00*37\r\n",
        ),
        (
            RmldSentence::Reading(RmldReading {
                seq: 9,
                ppm_m: vals(&[]),
                reflection: 0,
                status: RmldStatus(RmldStatus::NO_READING),
            }),
            "$RMLD,9,,0,01*1F\r\n",
        ),
        (
            RmldSentence::Reading(RmldReading {
                seq: 10,
                ppm_m: vals(&[-3, 99_999]),
                reflection: 100,
                status: RmldStatus(RmldStatus::OVER_RANGE | RmldStatus::WARMING_UP),
            }),
            "$RMLD,10,-0.3;9999.9,100,06*0D\r\n",
        ),
    ];
    for (s, want) in cases {
        let got = s.format::<80>().unwrap();
        assert_eq!(got.as_str(), want);
        assert_eq!(RmldSentence::parse(want.as_bytes()), Ok(s.clone()));
    }
}

/// The size bounds are part of the wire contract (buffers on both sides are sized by them).
#[test]
fn max_sizes_golden() {
    // 40 for an unsigned frame plus the 17-byte signature.
    assert_eq!(frame::MAX_PTU_FRAME, 57);
    // 226 for an unsigned frame plus the 17-byte signature.
    assert_eq!(frame::MAX_PLANNER_FRAME, 243);
    assert_eq!(apache_protocol::lrf::MAX_LINE, 38);
    assert_eq!(apache_protocol::rmld::MAX_LINE, 158);
}

/// A signed frame, byte for byte: version 2, the signature (link id, counter, tag) between
/// payload and CRC, the tag over version ++ seq ++ payload.
#[test]
fn signed_frame_golden() {
    use apache_protocol::sign::{compute_tag, Key, Signer, Verifier};
    let key = Key::new(core::array::from_fn(|i| i as u8));
    let mut signer = Signer::new(key.clone(), 1, 0x0102_0304_0506_0707);
    let msg = Request {
        id: 104,
        body: RequestBody::GoTo {
            target: PanTilt::new(1_000, -2_000),
            speed: 15_000,
        },
    };
    let mut buf = [0u8; 64];
    let n = frame::encode_signed(1, &msg, &mut signer, &mut buf).unwrap();
    let tag = compute_tag(
        &key,
        1,
        0x0102_0304_0506_0708,
        &[2, 1, 0, 0x68, 0x04, 0xd0, 0x0f, 0x9f, 0x1f, 0x98, 0x75],
    );
    let want = "03 02 01 1e 68 04 d0 0f 9f 1f 98 75 01 08 07 06 05 04 03 02 01 ec 07 0c fe 7f 49 f8 f1 f8 9e b1 bc 00";
    if hex(&buf[..n]) != want {
        eprintln!(
            "GOLDEN signed_go_to frame=\"{}\" tag=\"{}\"",
            hex(&buf[..n]),
            hex(&tag)
        );
        if printing() {
            return;
        }
    }
    assert_eq!(hex(&buf[..n]), want);
    assert_eq!(hex(&tag), "ec 07 0c fe 7f 49 f8 f1");
    let mut dec: Decoder<Request, 64> = Decoder::new();
    let mut v: Verifier<2> = Verifier::new(key, 0);
    let out: Vec<_> = buf[..n]
        .iter()
        .filter_map(|b| dec.push_verified(*b, &mut v))
        .collect();
    assert_eq!(out, vec![Ok((1, msg))]);
}

/// A signed PTU-link frame, byte for byte: a `Heartbeat` signed by the host as
/// `PTU_HOST_LINK_ID`, accepted by a verifier that takes that link only.
#[test]
fn signed_ptu_frame_golden() {
    use apache_protocol::ptu::{PTU_FIRMWARE_LINK_ID, PTU_HOST_LINK_ID};
    use apache_protocol::sign::{Key, Signer, Verifier};
    assert_eq!((PTU_HOST_LINK_ID, PTU_FIRMWARE_LINK_ID), (0x10, 0x11));
    let key = Key::new([0x5a; 32]);
    let mut signer = Signer::new(key.clone(), PTU_HOST_LINK_ID, 0x1122_3344_5566_7787);
    let msg = PtuCommand::Heartbeat {
        session: 0xDEAD_BEEF,
    };
    let mut buf = [0u8; frame::MAX_PTU_FRAME];
    let n = frame::encode_signed(0x0304, &msg, &mut signer, &mut buf).unwrap();
    let want = "1f 02 04 03 07 ef fd b6 f5 0d 10 88 77 66 55 44 33 22 11 6d 50 c0 08 43 b8 fa a3 08 e2 c6 2b 00";
    if hex(&buf[..n]) != want {
        eprintln!("GOLDEN signed_ptu_heartbeat frame=\"{}\"", hex(&buf[..n]));
        if printing() {
            return;
        }
    }
    assert_eq!(hex(&buf[..n]), want);
    let mut dec: Decoder<PtuCommand, { frame::MAX_PTU_FRAME }> = Decoder::new();
    let mut v: Verifier<1> = Verifier::new(key.clone(), 0).only_from(PTU_HOST_LINK_ID);
    let out: Vec<_> = buf[..n]
        .iter()
        .filter_map(|b| dec.push_verified(*b, &mut v))
        .collect();
    assert_eq!(out, vec![Ok((0x0304, msg))]);
    // Signed as the firmware (a reflected frame): refused.
    let mut fw = Signer::new(key, PTU_FIRMWARE_LINK_ID, 0x1122_3344_5566_7790);
    let n = frame::encode_signed(1, &msg, &mut fw, &mut buf).unwrap();
    let out: Vec<_> = buf[..n]
        .iter()
        .filter_map(|b| dec.push_verified(*b, &mut v))
        .collect();
    assert!(matches!(
        out[..],
        [Err(frame::FrameError::Unauthenticated(_))]
    ));
}

/// A signed firmware frame, byte for byte: a `State` (telemetry, the largest reply) signed
/// by the firmware as `PTU_FIRMWARE_LINK_ID`, within `MAX_PTU_FRAME`, accepted by the
/// daemon's verifier (firmware link only) and refused as a replay the second time.
#[test]
fn signed_ptu_telemetry_golden() {
    use apache_protocol::ptu::PTU_FIRMWARE_LINK_ID;
    use apache_protocol::sign::{Key, Signer, Verifier};
    let key = Key::new([0x5a; 32]);
    let mut signer = Signer::new(key.clone(), PTU_FIRMWARE_LINK_ID, 0x0001_0000);
    let msg = PtuReply::State(state());
    let mut buf = [0u8; frame::MAX_PTU_FRAME];
    let n = frame::encode_signed(0x0102, &msg, &mut signer, &mut buf).unwrap();
    let want = "15 02 02 01 02 95 9a ef 3a f1 c0 01 8a 6a a0 9c 01 f3 03 83 02 03 11 01 02 01 01 01 01 01 0d a9 fb 42 b2 71 14 a5 2c 11 6d 57 57 00";
    if hex(&buf[..n]) != want {
        eprintln!("GOLDEN signed_ptu_state frame=\"{}\"", hex(&buf[..n]));
        if printing() {
            return;
        }
    }
    assert_eq!(hex(&buf[..n]), want);
    let mut dec: Decoder<PtuReply, { frame::MAX_PTU_FRAME }> = Decoder::new();
    let mut v: Verifier<1> = Verifier::new(key, 0).only_from(PTU_FIRMWARE_LINK_ID);
    let out: Vec<_> = buf[..n]
        .iter()
        .filter_map(|b| dec.push_verified(*b, &mut v))
        .collect();
    assert_eq!(out, vec![Ok((0x0102, msg))]);
    let again: Vec<_> = buf[..n]
        .iter()
        .filter_map(|b| dec.push_verified(*b, &mut v))
        .collect();
    assert!(matches!(
        again[..],
        [Err(frame::FrameError::Unauthenticated(
            apache_protocol::sign::SignError::Stale { .. }
        ))]
    ));
}

#[test]
fn depthcam_golden() {
    use apache_protocol::depthcam::{
        emit_frame, parse_frame, DepthStatus, FrameHeader, GrabRequest, Intrinsics, MAX_FRAME_LEN,
    };
    let req = GrabRequest { id: 0x0102_0304 };
    let bytes = req.emit();
    assert_eq!(hex(&bytes), "44 43 52 51 04 03 02 01 07 48 36 31");
    assert_eq!(GrabRequest::parse(&bytes), Ok(req));
    let h = FrameHeader {
        request_id: 7,
        seq: 3,
        time_us: 1_000_000,
        width: 2,
        height: 1,
        intrinsics: Intrinsics {
            fx: 2.0,
            fy: 2.0,
            cx: 1.0,
            cy: 0.5,
        },
        status: DepthStatus::default(),
    };
    let mut out = vec![0u8; h.frame_len()];
    emit_frame(&h, &[1000, 0], &mut out).unwrap();
    // The status byte and three reserved bytes follow the intrinsics.
    assert_eq!(
        hex(&out),
        "44 43 46 52 07 00 00 00 03 00 00 00 40 42 0f 00 00 00 00 00 02 00 01 00 00 00 00 40 \
         00 00 00 40 00 00 80 3f 00 00 00 3f 00 00 00 00 e8 03 00 00 86 f6 46 87"
    );
    let (back, raw) = parse_frame(&out).unwrap();
    assert_eq!(back, h);
    assert_eq!(raw, &[0xe8, 0x03, 0x00, 0x00]);
    // A faulted camera's frame: the same with the fault bit (and so another CRC).
    let faulted = FrameHeader {
        status: DepthStatus(DepthStatus::FAULT),
        ..h
    };
    let mut bad = vec![0u8; faulted.frame_len()];
    emit_frame(&faulted, &[0, 0], &mut bad).unwrap();
    assert_eq!(
        hex(&bad),
        "44 43 46 52 07 00 00 00 03 00 00 00 40 42 0f 00 00 00 00 00 02 00 01 00 00 00 00 40 \
         00 00 00 40 00 00 80 3f 00 00 00 3f 01 00 00 00 00 00 00 00 96 21 61 5a"
    );
    let (back, _) = parse_frame(&bad).unwrap();
    assert!(!back.status.usable() && back.status.has(DepthStatus::FAULT));
    // The largest frame: 1280 × 800 depths, the header and the CRC.
    assert_eq!(MAX_FRAME_LEN, 44 + 2 * 1280 * 800 + 4);
}
