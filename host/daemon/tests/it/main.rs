//! The daemon against the simulated head (in memory, paused clock) and over PTYs: jobs,
//! requests, faults, restarts and RMLD timing, in one test binary.

mod bad_numbers;
mod bursts;
mod common;
mod depthcam;
mod estop_restart;
mod fallback;
mod faults;
mod jobs;
mod link_auth;
mod motion_safety;
mod paperlab;
mod plan_paperlab;
mod ptu_link;
mod recording;
mod refine_bounded;
mod refine_resume;
mod requests;
mod restart;
mod rmld_jitter;
mod triangulation;
