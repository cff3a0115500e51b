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
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::ptu::{byte_code, PanTilt};

/// Version of the planner link messages; `Hello` exchanges it.
pub const PLANNER_LINK_VERSION: u16 = 1;

/// Largest chunk of report data carried by one [`ResponseBody::ReportChunk`], bytes.
pub const REPORT_CHUNK: usize = 192;

/// Longest free-text detail in a Nack or Fault, bytes.
pub const DETAIL_LEN: usize = 64;

/// Most jobs listed by one [`ResponseBody::Jobs`].
pub const JOBS_PER_PAGE: usize = 8;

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

/// Why the daemon refused a request.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum NackCode {
    /// Another job or motion is in progress.
    Busy,
    /// The request is not valid in the daemon's state.
    InvalidState,
    /// A target or window leaves the soft limits or enters a keep-out zone.
    OutOfLimits,
    /// A parameter is malformed or out of range.
    InvalidArgument,
    /// No such job.
    UnknownJob,
    /// This daemon does not support the request.
    Unsupported,
    /// A device failed while serving the request.
    DeviceFault,
    /// A code this build does not know.
    Unknown(u8),
}

impl NackCode {
    /// The code's byte on the wire.
    pub const fn to_u8(self) -> u8 {
        match self {
            Self::Busy => 1,
            Self::InvalidState => 2,
            Self::OutOfLimits => 3,
            Self::InvalidArgument => 4,
            Self::UnknownJob => 5,
            Self::Unsupported => 6,
            Self::DeviceFault => 7,
            Self::Unknown(c) => c,
        }
    }

    /// The code for a byte from the wire.
    pub const fn from_u8(c: u8) -> Self {
        match c {
            1 => Self::Busy,
            2 => Self::InvalidState,
            3 => Self::OutOfLimits,
            4 => Self::InvalidArgument,
            5 => Self::UnknownJob,
            6 => Self::Unsupported,
            7 => Self::DeviceFault,
            c => Self::Unknown(c),
        }
    }
}

/// A fault the daemon reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum HeadFault {
    /// The PTU does not answer.
    PtuLost,
    /// The PTU reported a fault (see detail).
    PtuFault,
    /// The RMLD does not answer.
    RmldLost,
    /// The LRF does not answer.
    LrfLost,
    /// The journal could not be written.
    Journal,
    /// A code this build does not know.
    Unknown(u8),
}

impl HeadFault {
    /// The code's byte on the wire.
    pub const fn to_u8(self) -> u8 {
        match self {
            Self::PtuLost => 1,
            Self::PtuFault => 2,
            Self::RmldLost => 3,
            Self::LrfLost => 4,
            Self::Journal => 5,
            Self::Unknown(c) => c,
        }
    }

    /// The code for a byte from the wire.
    pub const fn from_u8(c: u8) -> Self {
        match c {
            1 => Self::PtuLost,
            2 => Self::PtuFault,
            3 => Self::RmldLost,
            4 => Self::LrfLost,
            5 => Self::Journal,
            c => Self::Unknown(c),
        }
    }

    /// The fault's bit in `Status::faults` (bit `code - 1`; unknown codes above 32 map to bit 31).
    pub const fn bit(self) -> u32 {
        let c = self.to_u8();
        if c == 0 {
            0
        } else if c > 32 {
            1 << 31
        } else {
            1 << (c - 1)
        }
    }
}

byte_code!(NackCode);
byte_code!(HeadFault);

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
}

/// Capability: risk-based inspection.
pub const CAP_RISK_BASED: u32 = 1 << 0;
/// Capability: adaptive refinement.
pub const CAP_ADAPTIVE: u32 = 1 << 1;
/// Capability: thermal-triggered confirm jobs.
pub const CAP_CONFIRM: u32 = 1 << 2;
/// Capability: jobs survive a restart and can be resumed.
pub const CAP_RESUME: u32 = 1 << 3;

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
