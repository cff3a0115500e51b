//! Planner link: the messages between the mission planner and the head daemon.
//!
//! The planner sends [`Request`]s, each with a request id of its choosing; the daemon answers
//! every request with exactly one [`Response`] carrying the same id, either the result or a
//! typed [`ResponseBody::Nack`]. Unsolicited [`Event`]s (progress, readings, leaks, faults,
//! state changes) may be interleaved at any time. Both directions travel in
//! [`crate::frame`] frames: planner → head frames carry a [`Request`], head → planner frames a
//! [`HeadToPlanner`].
//!
//! Every field is bounded (`heapless` strings and vectors), so a frame never exceeds
//! [`crate::frame`]'s `MAX_PLANNER_FRAME` and a small serial buffer suffices; large results
//! (the report JSON, the gas image PNG) are fetched in chunks with [`RequestBody::GetReport`].
//!
//! Units as in [`crate::units`]: angles in millidegrees, rates in millidegrees per second,
//! column densities in tenths of ppm·m, positions in millimetres.

use heapless::{String, Vec};
use postcard::experimental::max_size::MaxSize;
use serde::{Deserialize, Serialize};

use crate::ptu::PanTilt;

/// Version of the planner link messages; `Hello` exchanges it.
pub const PLANNER_LINK_VERSION: u16 = 1;

/// Largest chunk of report data carried by one [`ResponseBody::ReportChunk`], bytes.
pub const REPORT_CHUNK: usize = 192;

/// Longest free-text detail in a Nack or Fault, bytes.
pub const DETAIL_LEN: usize = 64;

/// Most jobs listed by one [`ResponseBody::Jobs`].
pub const JOBS_PER_PAGE: usize = 8;

/// The link id the daemon signs its frames with (see [`crate::sign`]); a daemon refuses
/// requests signed with it, a planner accepts only frames signed with it.
pub const DAEMON_LINK_ID: u8 = 0;

/// The link id a planner signs with unless told otherwise (each planner sharing a key and
/// running at the same time should have its own).
pub const PLANNER_LINK_ID: u8 = 1;

/// A pan/tilt window, millidegrees, inclusive.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
pub struct Window {
    /// Lower-left corner (lowest pan, lowest tilt).
    pub min: PanTilt,
    /// Upper-right corner (highest pan, highest tilt).
    pub max: PanTilt,
}

/// Beam spacing and sweep velocity of one risk level, or of a plain raster.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
pub struct LineParams {
    /// Distance between scan lines, millidegrees.
    pub spacing: u32,
    /// Sweep velocity along a line, millidegrees per second.
    pub velocity: u32,
}

/// Parameters of the risk-based strategy; zero in a field means "the daemon's default".
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, MaxSize)]
pub struct RiskParams {
    /// Spacing and velocity on high-risk (cylinder) regions.
    pub high: Option<LineParams>,
    /// Spacing and velocity on medium-risk (unknown) regions.
    pub medium: Option<LineParams>,
    /// Spacing and velocity on low-risk (planar) regions.
    pub low: Option<LineParams>,
    /// Dilation of high-risk regions, millidegrees.
    pub margin: Option<u32>,
    /// Insert local fine rasters around alarms in medium/low regions.
    pub adaptive: bool,
}

/// Scan strategy of an inspection.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
pub enum Strategy {
    /// Plain boustrophedon raster over the whole window.
    Raster(LineParams),
    /// Depth scan, segmentation, risk regions, regional rasters.
    RiskBased(RiskParams),
}

/// What `StartInspection` asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
pub struct InspectionRequest {
    /// Job id chosen by the planner (unique; reusing one is `InvalidArgument`).
    pub job_id: u32,
    /// The pan/tilt window to inspect.
    pub window: Window,
    /// The scan strategy.
    pub strategy: Strategy,
    /// Grid step of the LRF depth scan, millidegrees (0 = default).
    pub depth_resolution: u32,
}

/// Where the head stands in the world for one job: a robot carries it between inspection
/// points, so the planner names the point with the job (`StartInspectionAt`,
/// `StartConfirmAt`). World frame as in the contracts: metres become millimetres, x forward,
/// y left, z up; `yaw` is the world heading of pan = 0, about +z.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, MaxSize)]
pub struct HeadPose {
    /// Position of the pan/tilt axes' intersection `[x, y, z]`, world frame, millimetres
    /// (each within ±[`MAX_HEAD_POSITION_MM`]).
    pub position_mm: [i32; 3],
    /// World heading of pan = 0, millidegrees (within ±[`MAX_HEAD_YAW_MDEG`]).
    pub yaw: i32,
}

/// Largest head position coordinate a request may name, millimetres (10 km: a plant, not a
/// typo or a saturated number).
pub const MAX_HEAD_POSITION_MM: i32 = 10_000_000;

/// Largest head yaw a request may name, millidegrees (one turn either way).
pub const MAX_HEAD_YAW_MDEG: i32 = 360_000;

impl HeadPose {
    /// Whether every coordinate lies within [`MAX_HEAD_POSITION_MM`] and the yaw within
    /// [`MAX_HEAD_YAW_MDEG`] (the daemon refuses other poses; `i32::MIN` has no absolute
    /// value and is outside).
    pub const fn in_range(&self) -> bool {
        // `unsigned_abs` has no overflow (i32::MIN gives 2^31, outside every bound).
        const fn within(v: i32, max: i32) -> bool {
            v.unsigned_abs() <= max.unsigned_abs()
        }
        let [x, y, z] = self.position_mm;
        within(x, MAX_HEAD_POSITION_MM)
            && within(y, MAX_HEAD_POSITION_MM)
            && within(z, MAX_HEAD_POSITION_MM)
            && within(self.yaw, MAX_HEAD_YAW_MDEG)
    }
}

/// What `StartConfirm` asks for: a confirming gas scan around a suspected leak.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
pub struct ConfirmRequest {
    /// Job id chosen by the planner.
    pub job_id: u32,
    /// Centre of the suspected leak, millidegrees.
    pub center: PanTilt,
    /// Half-width of the window scanned around it, millidegrees (0 = default).
    pub radius: u32,
}

/// Which part of a job's report to fetch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
pub enum ReportPart {
    /// The report JSON (UTF-8).
    Json,
    /// The gas concentration image (PNG).
    GasImage,
    /// The risk map (PNG).
    RiskMap,
}

/// A request from the planner.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
pub struct Request {
    /// Id echoed in the response.
    pub id: u32,
    /// What is asked.
    pub body: RequestBody,
}

/// The body of a request.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
pub enum RequestBody {
    /// Introduce the client and exchange versions.
    Hello {
        /// The client's planner link version.
        version: u16,
        /// Free-text client name.
        client: String<32>,
    },
    /// Liveness check.
    Ping {
        /// Echoed in `Pong`.
        nonce: u32,
    },
    /// Current state, pose, faults and job.
    GetStatus,
    /// Home the PTU.
    Home,
    /// Point the head.
    GoTo {
        /// Target, millidegrees.
        target: PanTilt,
        /// Speed, millidegrees per second (0 = full speed).
        speed: u32,
    },
    /// Controlled stop of all motion (pauses a running job).
    Stop,
    /// Emergency stop: motion stops now, the head latches `EStop`.
    EStop,
    /// Leave `EStop` (after the cause is cleared).
    ClearEStop,
    /// Start an inspection job.
    StartInspection(InspectionRequest),
    /// Start a confirming gas scan around a suspected leak.
    StartConfirm(ConfirmRequest),
    /// Abort a job.
    Abort {
        /// The job.
        job_id: u32,
    },
    /// Resume a paused or interrupted job.
    Resume {
        /// The job.
        job_id: u32,
    },
    /// Fetch a chunk of a job's report.
    GetReport {
        /// The job.
        job_id: u32,
        /// Which part.
        part: ReportPart,
        /// Byte offset of the chunk.
        offset: u32,
    },
    /// List jobs, starting at the `start`-th newest.
    ListJobs {
        /// Index of the first job listed (0 = newest).
        start: u32,
    },
    /// The planner link's counters (authentication and damaged frames).
    GetLinkStats,
    /// The PTU link's counters as the daemon sees them: the firmware's replies and
    /// telemetry it accepted and refused (unsigned, forged, replayed) and damaged frames.
    GetPtuLinkStats,
    /// Start an inspection job from a head pose of its own (appended after every older
    /// variant, so older frames decode unchanged; a daemon without [`CAP_HEAD_POSE`]
    /// answers it `InvalidArgument` "malformed request" and starts nothing).
    StartInspectionAt {
        /// The inspection, as `StartInspection` carries it.
        request: InspectionRequest,
        /// Where the head stands for this job, instead of the daemon's configured `[head]`.
        head: HeadPose,
    },
    /// Start a confirming gas scan from a head pose of its own (appended after every older
    /// variant, so older frames decode unchanged; a daemon without
    /// [`CAP_CONFIRM_HEAD_POSE`], even one with [`CAP_HEAD_POSE`], answers it
    /// `InvalidArgument` "malformed request" and starts nothing).
    StartConfirmAt {
        /// The confirming scan, as `StartConfirm` carries it.
        request: ConfirmRequest,
        /// Where the head stands for this job, instead of the daemon's configured `[head]`.
        head: HeadPose,
    },
}

/// The daemon's state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
pub enum HeadState {
    /// Ready for a job.
    Idle,
    /// Homing the PTU.
    Homing,
    /// LRF depth scan of a job.
    DepthScan,
    /// Planning a job's gas scan.
    Planning,
    /// Executing a job's gas scan.
    GasScan,
    /// A job is paused (stop, device lost) and can be resumed.
    Paused,
    /// A fault stops all jobs until cleared.
    Fault,
    /// Emergency stop latched.
    EStop,
}

impl HeadState {
    /// The stable snake_case name of the state, as logs, JSON and the command line print it.
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Idle => "idle",
            Self::Homing => "homing",
            Self::DepthScan => "depth_scan",
            Self::Planning => "planning",
            Self::GasScan => "gas_scan",
            Self::Paused => "paused",
            Self::Fault => "fault",
            Self::EStop => "estop",
        }
    }
}

/// Status of a job.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
pub enum JobState {
    /// Running now.
    Running,
    /// Paused or interrupted (e.g. by a restart); can be resumed.
    Resumable,
    /// Finished; the report is available.
    Done,
    /// Aborted by the planner.
    Aborted,
    /// Failed; the report says why.
    Failed,
    /// Finished, but part of the planned work was dropped (unsafe under the limits and
    /// keep-outs in force, or refused); the report's faults say what.
    Incomplete,
}

impl JobState {
    /// The stable snake_case name of the state, as logs, JSON and the command line print it.
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Running => "running",
            Self::Resumable => "resumable",
            Self::Done => "done",
            Self::Aborted => "aborted",
            Self::Failed => "failed",
            Self::Incomplete => "incomplete",
        }
    }
}

/// One line of `ListJobs`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
pub struct JobSummary {
    /// The job id.
    pub job_id: u32,
    /// Its state.
    pub state: JobState,
    /// Gas readings taken so far.
    pub readings: u32,
    /// Leaks found so far.
    pub leaks: u16,
}

/// `GetStatus` result.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
pub struct Status {
    /// The daemon's state.
    pub state: HeadState,
    /// Last known pose, millidegrees.
    pub pose: PanTilt,
    /// Whether the PTU is homed.
    pub homed: bool,
    /// Active faults, a bit set of `HeadFault::bit()`.
    pub faults: u32,
    /// The current job, if any.
    pub job: Option<u32>,
}

/// `GetLinkStats` result: what the daemon's planner links accepted and refused since start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, MaxSize)]
pub struct LinkCounters {
    /// Whether the daemon requires signed frames (a key is configured).
    pub signed: bool,
    /// Frames whose signature was accepted (0 without a key).
    pub accepted: u32,
    /// Frames refused for carrying no signature.
    pub unsigned: u32,
    /// Frames refused for a bad tag (forged, damaged, another key).
    pub bad_tag: u32,
    /// Frames refused as replays (counter not newer than the last accepted).
    pub replayed: u32,
    /// Frames refused for another reason (the daemon's own link id, too many links).
    pub refused_other: u32,
    /// Frames that failed their CRC.
    pub bad_crc: u32,
    /// Other damaged frames (COBS, overflow, too short, unknown version).
    pub bad_frames: u32,
}

enum_with_unknown! {
    /// Why the daemon refused a request.
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    #[non_exhaustive]
    pub enum NackCode {
        /// Another job or motion is in progress.
        Busy = 1 => "busy",
        /// The request is not valid in the daemon's state.
        InvalidState = 2 => "invalid_state",
        /// A target or window leaves the soft limits or enters a keep-out zone.
        OutOfLimits = 3 => "out_of_limits",
        /// A parameter is malformed or out of range.
        InvalidArgument = 4 => "invalid_argument",
        /// No such job.
        UnknownJob = 5 => "unknown_job",
        /// This daemon does not support the request.
        Unsupported = 6 => "unsupported",
        /// A device failed while serving the request.
        DeviceFault = 7 => "device_fault",
        /// The frame's signature was refused (unsigned, forged or replayed); not executed.
        Unauthenticated = 8 => "unauthenticated",
        /// The frame failed its CRC; not executed, resend it. The id is read from the damaged
        /// frame and may itself be damaged.
        Corrupted = 9 => "corrupted",
    }
}

enum_with_unknown! {
    /// A fault the daemon reports.
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    #[non_exhaustive]
    pub enum HeadFault {
        /// The PTU does not answer.
        PtuLost = 1 => "ptu_lost",
        /// The PTU reported a fault (see detail).
        PtuFault = 2 => "ptu_fault",
        /// The RMLD does not answer.
        RmldLost = 3 => "rmld_lost",
        /// The LRF does not answer.
        LrfLost = 4 => "lrf_lost",
        /// The journal could not be written.
        Journal = 5 => "journal",
    }
}

impl HeadFault {
    /// The fault's bit in `Status::faults` (bit `code - 1`; unknown codes above 32 map to bit 31).
    pub const fn bit(self) -> u32 {
        match self.to_u8() {
            0 => 0,
            c @ 1..=32 => 1 << c.wrapping_sub(1),
            _ => 1 << 31,
        }
    }
}

/// A response to the request with the same id.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
pub struct Response {
    /// The request's id.
    pub id: u32,
    /// The result.
    pub body: ResponseBody,
}

/// The body of a response.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
pub enum ResponseBody {
    /// Answer to `Hello`.
    Hello {
        /// The daemon's planner link version.
        version: u16,
        /// The PTU firmware's protocol version (0 if unknown).
        ptu_version: u8,
        /// Capability bits, see the `CAP_*` constants.
        capabilities: u32,
    },
    /// Answer to `Ping`.
    Pong {
        /// The ping's nonce.
        nonce: u32,
    },
    /// Answer to `GetStatus`.
    Status(Status),
    /// The request was accepted (motion commands, stop, abort, resume, estop).
    Ok,
    /// An inspection or confirm job was started.
    JobStarted {
        /// Its id.
        job_id: u32,
    },
    /// A chunk of a report part.
    ReportChunk {
        /// The job.
        job_id: u32,
        /// The part.
        part: ReportPart,
        /// Offset of `data` in the part.
        offset: u32,
        /// Total length of the part, bytes.
        total: u32,
        /// The bytes.
        data: Vec<u8, REPORT_CHUNK>,
    },
    /// Answer to `ListJobs`.
    Jobs {
        /// The jobs, newest first.
        jobs: Vec<JobSummary, JOBS_PER_PAGE>,
        /// Whether more jobs follow.
        more: bool,
    },
    /// The request was refused.
    Nack {
        /// Why.
        code: NackCode,
        /// Free-text detail for people.
        detail: String<DETAIL_LEN>,
    },
    /// Answer to `GetLinkStats`.
    LinkStats(LinkCounters),
    /// Answer to `GetPtuLinkStats`: the same counters for the frames from the PTU (`signed`:
    /// the daemon requires the firmware's signature).
    PtuLinkStats(LinkCounters),
}

/// Capability: risk-based inspection.
pub const CAP_RISK_BASED: u32 = 1 << 0;
/// Capability: adaptive refinement.
pub const CAP_ADAPTIVE: u32 = 1 << 1;
/// Capability: thermal-triggered confirm jobs.
pub const CAP_CONFIRM: u32 = 1 << 2;
/// Capability: jobs survive a restart and can be resumed.
pub const CAP_RESUME: u32 = 1 << 3;
/// Capability: `StartInspectionAt` (a head pose per inspection job).
pub const CAP_HEAD_POSE: u32 = 1 << 4;
/// Capability: `StartConfirmAt` (a head pose per confirm job; a daemon of the stop that added
/// [`CAP_HEAD_POSE`] has that bit but not this one, nor the variant).
pub const CAP_CONFIRM_HEAD_POSE: u32 = 1 << 5;

/// An unsolicited event.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
pub enum Event {
    /// Progress of a job.
    Progress {
        /// The job.
        job_id: u32,
        /// Its phase.
        phase: HeadState,
        /// Work done, in units of the phase (segments, cells).
        done: u32,
        /// Work in all.
        total: u32,
    },
    /// A gas reading, tagged with the beam's pose at its own time.
    GasReading {
        /// The job.
        job_id: u32,
        /// Index of the reading in the job (0, 1, ...), for gap-free acknowledgement.
        index: u32,
        /// Job time of the reading, milliseconds since the gas scan started.
        time_ms: u32,
        /// Beam pose, millidegrees.
        pose: PanTilt,
        /// Column density, tenths of ppm·m.
        ppm_m_x10: i32,
    },
    /// A leak was localised.
    LeakFound {
        /// The job.
        job_id: u32,
        /// Pose of the peak, millidegrees.
        pose: PanTilt,
        /// Peak column density above background, tenths of ppm·m.
        peak_ppm_m_x10: i32,
        /// Position in the world frame, millimetres, if the depth is known.
        position_mm: Option<[i32; 3]>,
    },
    /// A fault appeared.
    Fault {
        /// Which.
        code: HeadFault,
        /// Free-text detail for people.
        detail: String<DETAIL_LEN>,
    },
    /// The daemon changed state.
    StateChanged {
        /// Old state.
        from: HeadState,
        /// New state.
        to: HeadState,
    },
}

/// Everything the daemon sends to the planner.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
pub enum HeadToPlanner {
    /// A response to a request.
    Response(Response),
    /// An unsolicited event.
    Event(Event),
}

/// A Nack response body with `detail` truncated to fit (at a character boundary).
pub fn nack(code: NackCode, detail: &str) -> ResponseBody {
    ResponseBody::Nack {
        code,
        detail: truncated(detail),
    }
}

/// `s` truncated to at most `N` bytes at a character boundary.
pub fn truncated<const N: usize>(s: &str) -> String<N> {
    let mut out = String::new();
    for ch in s.chars() {
        if out.push(ch).is_err() {
            break;
        }
    }
    out
}

/// Everything the planner sends to the daemon (an alias: every planner frame is a request).
pub type PlannerToHead = Request;

#[cfg(test)]
mod tests {
    use super::*;
    use core::fmt::Write as _;

    /// What `Display` prints (no_std: no `to_string`).
    fn shown(d: impl core::fmt::Display) -> heapless::String<32> {
        let mut s = heapless::String::new();
        write!(s, "{d}").unwrap();
        s
    }

    #[test]
    fn code_names_are_the_ones_the_command_line_prints() {
        let faults = [
            (HeadFault::PtuLost, "ptu_lost"),
            (HeadFault::PtuFault, "ptu_fault"),
            (HeadFault::RmldLost, "rmld_lost"),
            (HeadFault::LrfLost, "lrf_lost"),
            (HeadFault::Journal, "journal"),
            (HeadFault::Unknown(9), "unknown"),
        ];
        for (f, name) in faults {
            assert_eq!(f.as_str(), name);
        }
        assert_eq!(NackCode::UnknownJob.as_str(), "unknown_job");
        assert_eq!(shown(NackCode::DeviceFault), "device_fault");
        assert_eq!(shown(HeadFault::Unknown(0x2a)), "unknown(0x2a)");
        assert_eq!(HeadState::DepthScan.as_str(), "depth_scan");
        assert_eq!(HeadState::EStop.as_str(), "estop");
        assert_eq!(JobState::Resumable.as_str(), "resumable");
    }

    #[test]
    fn head_poses_beyond_the_bounds_are_out_of_range() {
        let p = |x: i32, yaw: i32| HeadPose {
            position_mm: [0, x, 0],
            yaw,
        };
        assert!(p(0, 0).in_range());
        assert!(p(MAX_HEAD_POSITION_MM, -MAX_HEAD_YAW_MDEG).in_range());
        assert!(!p(MAX_HEAD_POSITION_MM + 1, 0).in_range());
        assert!(!p(i32::MIN, 0).in_range());
        assert!(!p(0, MAX_HEAD_YAW_MDEG + 1).in_range());
        assert!(!p(0, i32::MIN).in_range());
    }

    #[test]
    fn every_byte_round_trips_through_from() {
        for c in 0..=u8::MAX {
            assert_eq!(u8::from(NackCode::from(c)), c);
            assert_eq!(u8::from(HeadFault::from(c)), c);
            assert_eq!(HeadFault::from(c), HeadFault::from_u8(c));
        }
        assert_eq!(HeadFault::from(5), HeadFault::Journal);
        assert_eq!(NackCode::from(0), NackCode::Unknown(0));
        assert_eq!(HeadFault::from(0).bit(), 0);
        assert_eq!(HeadFault::Journal.bit(), 1 << 4);
        assert_eq!(HeadFault::from(32).bit(), 1 << 31);
        assert_eq!(HeadFault::from(200).bit(), 1 << 31);
    }
}
