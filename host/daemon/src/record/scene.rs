//! The writer thread's side of a recording: the Foxglove channels of one job and the
//! messages built from the job's [`Item`]s (transform tree, cloud, scan lines, beams, gas
//! image, leaks, log, and the JSON records a replay needs).

use std::io::BufWriter;
use std::sync::Arc;

use apache_analysis::planning::{
    direction, DepthGrid, GasImage, Leak, PlannerConfig, Reading, Risk, RiskMap, Segment, Window,
};
use foxglove::messages::{
    line_primitive, log, packed_element_field, Color, FrameTransform, FrameTransforms,
    LinePrimitive, Log, PackedElementField, Point3, PointCloud, Pose, Quaternion, RawImage,
    SceneEntity, SceneUpdate, SpherePrimitive, TextPrimitive, Timestamp, Vector3,
};
use foxglove::{Channel, Context, McapWriterHandle, RawChannel, Schema};
use serde::Serialize;

use super::{Item, LogLevel, RecordError};
use crate::config::HeadGeometry;

/// Topic names (see `docs/foxglove.md`).
pub mod topics {
    /// `foxglove.FrameTransforms`: world→head→pan→tilt→{rmld, lrf}.
    pub const TF: &str = "/tf";
    /// `foxglove.PointCloud`: the depth scan, coloured by risk.
    pub const CLOUD: &str = "/lrf/cloud";
    /// `foxglove.SceneUpdate`: the plan's scan lines (sweeps) and slews.
    pub const PLAN: &str = "/plan/scan_lines";
    /// `foxglove.SceneUpdate`: the latest RMLD beams, coloured by reading.
    pub const BEAMS: &str = "/rmld/beams";
    /// `foxglove.RawImage`: the gas image as it grows (rgb8).
    pub const GAS_IMAGE: &str = "/gas/image";
    /// `foxglove.SceneUpdate`: the leaks found, numbered, with their peaks.
    pub const LEAKS: &str = "/gas/leaks";
    /// `foxglove.Log`: job phases, faults, the end.
    pub const LOG: &str = "/job/log";
    /// JSON `apache.Job`: the job's specification and the head's pose.
    pub const JOB: &str = "/apache/job";
    /// JSON `apache.Reading`: one per RMLD reading, as in readings.jsonl.
    pub const READING: &str = "/apache/reading";
    /// JSON `apache.DepthGrid`: the depth the gas image is placed with (or `null`).
    pub const DEPTH: &str = "/apache/depth";
    /// JSON `apache.ReportInputs`: what the report is built from besides readings and depth.
    pub const OUTCOME: &str = "/apache/outcome";
}

/// Frame ids of the transform tree.
pub mod frames {
    /// The world (scene) frame.
    pub const WORLD: &str = "world";
    /// The head frame: origin at the axes, x at pan = tilt = 0, z up.
    pub const HEAD: &str = "head";
    /// Turned by the pan angle about the head's z.
    pub const PAN: &str = "pan";
    /// Tilted by the tilt angle (positive up) in the pan frame: x is the beam.
    pub const TILT: &str = "tilt";
    /// The RMLD's beam (co-aligned with the tilt frame's x).
    pub const RMLD: &str = "rmld";
    /// The LRF's beam (co-aligned with the RMLD).
    pub const LRF: &str = "lrf";
}

/// Beams kept on screen: entity ids cycle through this many.
const BEAMS_SHOWN: u32 = 60;

/// Length of a beam without a range, m.
const BEAM_DEFAULT_M: f64 = 5.0;

/// Scan time between two rebuilds of the growing gas image, s.
const GAS_IMAGE_EVERY_S: f64 = 5.0;

/// JSON schema of `/apache/reading` (the other JSON topics are plain objects).
const READING_SCHEMA: &str = r#"{"title":"apache.Reading","type":"object","properties":{
"index":{"type":"integer","description":"reading number (readings.jsonl's index)"},
"time_s":{"type":"number","description":"s since the gas scan began"},
"pan_deg":{"type":"number","description":"beam pan, degrees, head frame"},
"tilt_deg":{"type":"number","description":"beam tilt, degrees, head frame"},
"range_m":{"type":["number","null"],"description":"LRF range, m"},
"ppm_m":{"type":"number","description":"column, ppm·m, background included"},
"rmld_status":{"type":"integer","description":"RMLD status bits"},
"reflection_pct":{"type":"integer","description":"RMLD reflection, percent"}}}"#;

/// A JSON record on `/apache/reading`.
#[derive(Serialize)]
struct ReadingRecord<'a> {
    index: u32,
    #[serde(flatten)]
    reading: &'a Reading,
}

/// A JSON record on `/apache/job`.
#[derive(Serialize)]
struct JobRecord<'a> {
    spec: &'a crate::journal::JobSpec,
    head: &'a HeadGeometry,
}

/// What the writer knows of the job, for the growing gas image and the frames.
struct JobView {
    window: Window,
    planner: PlannerConfig,
}

/// The channels of one job's recording and the MCAP file they are written to.
pub(super) struct Writer {
    mcap: Option<McapWriterHandle<BufWriter<std::fs::File>>>,
    tf: Channel<FrameTransforms>,
    cloud: Channel<PointCloud>,
    plan: Channel<SceneUpdate>,
    beams: Channel<SceneUpdate>,
    gas_image: Channel<RawImage>,
    leaks: Channel<SceneUpdate>,
    log: Channel<Log>,
    job: Arc<RawChannel>,
    reading: Arc<RawChannel>,
    depth: Arc<RawChannel>,
    outcome: Arc<RawChannel>,
    head: HeadGeometry,
    view: Option<JobView>,
    readings: Vec<Reading>,
    next_image_s: f64,
    refinements: u32,
}

/// A JSON channel with a JSON schema.
fn json_channel(
    ctx: &Arc<Context>,
    topic: &str,
    name: &str,
    schema: &'static str,
) -> Result<Arc<RawChannel>, RecordError> {
    Ok(ctx
        .channel_builder(topic)
        .message_encoding("json")
        .schema(Schema::new(name, "jsonschema", schema.as_bytes()))
        .build_raw()?)
}

impl Writer {
    /// The job's channels on `ctx`, written to `mcap` (and to live clients of `ctx`).
    pub(super) fn new(
        ctx: &Arc<Context>,
        mcap: McapWriterHandle<BufWriter<std::fs::File>>,
    ) -> Result<Self, RecordError> {
        Ok(Self {
            mcap: Some(mcap),
            tf: ctx.channel_builder(topics::TF).build(),
            cloud: ctx.channel_builder(topics::CLOUD).build(),
            plan: ctx.channel_builder(topics::PLAN).build(),
            beams: ctx.channel_builder(topics::BEAMS).build(),
            gas_image: ctx.channel_builder(topics::GAS_IMAGE).build(),
            leaks: ctx.channel_builder(topics::LEAKS).build(),
            log: ctx.channel_builder(topics::LOG).build(),
            job: json_channel(
                ctx,
                topics::JOB,
                "apache.Job",
                r#"{"title":"apache.Job","type":"object"}"#,
            )?,
            reading: json_channel(ctx, topics::READING, "apache.Reading", READING_SCHEMA)?,
            depth: json_channel(
                ctx,
                topics::DEPTH,
                "apache.DepthGrid",
                r#"{"title":"apache.DepthGrid","type":["object","null"]}"#,
            )?,
            outcome: json_channel(
                ctx,
                topics::OUTCOME,
                "apache.ReportInputs",
                r#"{"title":"apache.ReportInputs","type":"object"}"#,
            )?,
            head: HeadGeometry::default(),
            view: None,
            readings: Vec::new(),
            next_image_s: f64::NEG_INFINITY,
            refinements: 0,
        })
    }

    /// Writes the messages of one item logged at `t` (ns since the Unix epoch).
    pub(super) fn write(&mut self, t: u64, item: Item) {
        let ts = timestamp(t);
        match item {
            Item::Start { spec, head } => {
                self.head = head;
                log_json(
                    &self.job,
                    t,
                    &JobRecord {
                        spec: &spec,
                        head: &head,
                    },
                );
                self.view = Some(JobView {
                    window: spec.window,
                    planner: spec.planner.clone(),
                });
                self.log.log_with_time(
                    &log_line(
                        ts,
                        LogLevel::Info,
                        &format!("job {} ({}) started", spec.job_id, spec.kind.strategy()),
                    ),
                    t,
                );
            }
            Item::Pose(p) => self
                .tf
                .log_with_time(&transforms(ts, &self.head, p[0], p[1]), t),
            Item::Reading { index, reading } => {
                log_json(
                    &self.reading,
                    t,
                    &ReadingRecord {
                        index,
                        reading: &reading,
                    },
                );
                self.beams.log_with_time(&beam(ts, index, &reading), t);
                self.readings.push(reading);
                self.maybe_gas_image(ts, t, reading.time_s);
            }
            Item::Plan {
                segments,
                refinement,
            } => {
                let id = if refinement {
                    self.refinements = self.refinements.saturating_add(1);
                    format!("refinement/{}", self.refinements)
                } else {
                    "plan".to_string()
                };
                self.plan.log_with_time(&scan_lines(ts, &id, &segments), t);
            }
            Item::Cloud { grid, risk } => self
                .cloud
                .log_with_time(&cloud(ts, &grid, risk.as_deref()), t),
            Item::Log { level, text } => self.log.log_with_time(&log_line(ts, level, &text), t),
            Item::Depth(d) => log_json(&self.depth, t, &d),
            Item::Outcome(o) => {
                log_json(&self.outcome, t, &o);
                let text = format!("job {} ended {}", o.job_id, o.state);
                let level = match o.state.as_str() {
                    "done" => LogLevel::Info,
                    "incomplete" | "aborted" => LogLevel::Warning,
                    _ => LogLevel::Error,
                };
                self.log.log_with_time(&log_line(ts, level, &text), t);
            }
            Item::Leaks { leaks, image } => {
                self.gas_image.log_with_time(&gas_image(ts, &image), t);
                self.leaks.log_with_time(&leak_markers(ts, &leaks), t);
            }
        }
    }

    /// Rebuilds the growing gas image every [`GAS_IMAGE_EVERY_S`] of scan time (here, off
    /// the control loop; without depth, so the background is the readings' median).
    fn maybe_gas_image(&mut self, ts: Timestamp, t: u64, time_s: f64) {
        let Some(v) = self.view.as_ref() else { return };
        if time_s < self.next_image_s {
            return;
        }
        self.next_image_s = time_s + GAS_IMAGE_EVERY_S;
        let g = GasImage::build(&self.readings, &v.window, &v.planner, None);
        self.gas_image.log_with_time(&gas_image(ts, &g), t);
    }

    /// Closes the channels and finishes the file.
    pub(super) fn close(&mut self) -> Result<(), RecordError> {
        self.tf.close();
        self.cloud.close();
        self.plan.close();
        self.beams.close();
        self.gas_image.close();
        self.leaks.close();
        self.log.close();
        for c in [&self.job, &self.reading, &self.depth, &self.outcome] {
            c.close();
        }
        if let Some(m) = self.mcap.take() {
            m.close()?;
        }
        Ok(())
    }
}

/// Logs `value` as JSON on `ch` at `t` (a value that does not serialise is skipped: the
/// recording is a view, the journal the record).
fn log_json(ch: &RawChannel, t: u64, value: &impl Serialize) {
    if let Ok(b) = serde_json::to_vec(value) {
        ch.log_with_meta(&b, foxglove::PartialMetadata::with_log_time(t));
    }
}

/// A Foxglove timestamp from ns since the Unix epoch.
fn timestamp(t: u64) -> Timestamp {
    let sec = u32::try_from(t / 1_000_000_000).unwrap_or(u32::MAX);
    Timestamp::new(sec, (t % 1_000_000_000) as u32)
}

/// Rotation by `angle_rad` about the unit axis `a`.
fn rotation(a: [f64; 3], angle_rad: f64) -> Quaternion {
    let (s, c) = (angle_rad / 2.0).sin_cos();
    Quaternion {
        x: a[0] * s,
        y: a[1] * s,
        z: a[2] * s,
        w: c,
    }
}

fn vec3(p: [f64; 3]) -> Vector3 {
    Vector3 {
        x: p[0],
        y: p[1],
        z: p[2],
    }
}

fn point(p: [f64; 3]) -> Point3 {
    Point3 {
        x: p[0],
        y: p[1],
        z: p[2],
    }
}

fn tf(ts: Timestamp, parent: &str, child: &str, t: [f64; 3], q: Quaternion) -> FrameTransform {
    FrameTransform {
        timestamp: Some(ts),
        parent_frame_id: parent.into(),
        child_frame_id: child.into(),
        translation: Some(vec3(t)),
        rotation: Some(q),
    }
}

/// The transform tree at a PTU pose: world→head (the head's place and yaw), head→pan (pan
/// about z), pan→tilt (tilt up is a rotation by −tilt about y, so the beam along x rises),
/// tilt→rmld and tilt→lrf (co-aligned, identity).
pub fn transforms(
    ts: Timestamp,
    head: &HeadGeometry,
    pan_deg: f64,
    tilt_deg: f64,
) -> FrameTransforms {
    let id = rotation([0.0, 0.0, 1.0], 0.0);
    FrameTransforms {
        transforms: vec![
            tf(
                ts,
                frames::WORLD,
                frames::HEAD,
                head.position_m,
                rotation([0.0, 0.0, 1.0], head.yaw_deg.to_radians()),
            ),
            tf(
                ts,
                frames::HEAD,
                frames::PAN,
                [0.0; 3],
                rotation([0.0, 0.0, 1.0], pan_deg.to_radians()),
            ),
            tf(
                ts,
                frames::PAN,
                frames::TILT,
                [0.0; 3],
                rotation([0.0, 1.0, 0.0], -tilt_deg.to_radians()),
            ),
            tf(ts, frames::TILT, frames::RMLD, [0.0; 3], id),
            tf(ts, frames::TILT, frames::LRF, [0.0; 3], id),
        ],
    }
}

/// The pan and tilt (degrees) of a transform tree made by `transforms`, if it has them.
pub fn pose_of(t: &FrameTransforms) -> Option<[f64; 2]> {
    let angle = |child: &str, axis: usize| {
        let q = t
            .transforms
            .iter()
            .find(|f| f.child_frame_id == child)?
            .rotation?;
        let s = [q.x, q.y, q.z][axis];
        Some((2.0 * s.atan2(q.w)).to_degrees())
    };
    Some([angle(frames::PAN, 2)?, -angle(frames::TILT, 1)?])
}

fn rgba(c: [f64; 3], a: f64) -> Color {
    Color {
        r: c[0],
        g: c[1],
        b: c[2],
        a,
    }
}

/// A blue→green→yellow→red ramp over `x` in [0, 1].
fn ramp(x: f64) -> [f64; 3] {
    let x = if x.is_finite() {
        x.clamp(0.0, 1.0)
    } else {
        0.0
    };
    if x < 0.5 {
        [0.0, 2.0 * x, 1.0 - 2.0 * x]
    } else {
        [2.0 * (x - 0.5), 1.0 - 2.0 * (x - 0.5), 0.0]
    }
}

/// The colour of a risk class (as in risk.png: high red, medium orange, low green, out grey).
fn risk_colour(r: Risk) -> [f64; 3] {
    match r {
        Risk::High => [0.9, 0.1, 0.1],
        Risk::Medium => [1.0, 0.6, 0.0],
        Risk::Low => [0.2, 0.7, 0.3],
        Risk::Out => [0.5, 0.5, 0.5],
    }
}

/// The depth grid's returns as head-frame points (x, y, z float32, rgba uint8), coloured by
/// the risk of their cell.
pub fn cloud(ts: Timestamp, grid: &DepthGrid, risk: Option<&RiskMap>) -> PointCloud {
    use packed_element_field::NumericType;
    let mut data = Vec::with_capacity(grid.ranges_m.len() * 16);
    for row in 0..grid.rows {
        for col in 0..grid.cols {
            let Some(range) = grid.get(col, row) else {
                continue;
            };
            let (pan, tilt) = (
                grid.pan0_deg + col as f64 * grid.step_deg,
                grid.tilt0_deg + row as f64 * grid.step_deg,
            );
            let d = direction(pan, tilt);
            for k in d {
                data.extend_from_slice(&((k * range) as f32).to_le_bytes());
            }
            let r = risk.map_or(Risk::Out, |m| risk_at(m, pan, tilt));
            let c = risk_colour(r);
            data.extend(c.map(|v| (v * 255.0).round() as u8));
            data.push(255);
        }
    }
    let f = |name: &str, offset: u32, t: NumericType| PackedElementField {
        name: name.into(),
        offset,
        r#type: t as i32,
    };
    PointCloud {
        timestamp: Some(ts),
        frame_id: frames::HEAD.into(),
        pose: None,
        point_stride: 16,
        fields: vec![
            f("x", 0, NumericType::Float32),
            f("y", 4, NumericType::Float32),
            f("z", 8, NumericType::Float32),
            f("red", 12, NumericType::Uint8),
            f("green", 13, NumericType::Uint8),
            f("blue", 14, NumericType::Uint8),
            f("alpha", 15, NumericType::Uint8),
        ],
        data: data.into(),
    }
}

/// The risk class of the cell of `m` at (pan, tilt); `Out` outside the map.
fn risk_at(m: &RiskMap, pan: f64, tilt: f64) -> Risk {
    let c = ((pan - m.pan0_deg) / m.step_deg).round();
    let r = ((tilt - m.tilt0_deg) / m.step_deg).round();
    if !(c >= 0.0 && r >= 0.0 && (c as usize) < m.cols && (r as usize) < m.rows) {
        return Risk::Out;
    }
    m.cells
        .get(r as usize * m.cols + c as usize)
        .copied()
        .unwrap_or(Risk::Out)
}

/// A head-frame point `range` metres along the beam at (pan, tilt).
fn along(pan: f64, tilt: f64, range: f64) -> [f64; 3] {
    direction(pan, tilt).map(|k| k * range)
}

/// The plan as lines on a 5 m sphere around the head: sweeps coloured by risk (thick),
/// slews thin and grey, so the two read apart.
pub fn scan_lines(ts: Timestamp, id: &str, segs: &[Segment]) -> SceneUpdate {
    const R: f64 = 5.0;
    const SLEW: [f64; 3] = [0.6, 0.6, 0.6];
    let mut lines = Vec::new();
    let mut at: Option<[f64; 2]> = None;
    for s in segs {
        let (from, to, colour, thickness) = match *s {
            Segment::Sweep { from, to, risk, .. } => (from, to, risk_colour(risk), 3.0),
            Segment::Slew { to } => (at.unwrap_or(to), to, SLEW, 1.0),
        };
        // Getting to a sweep's start is a slew too.
        if let Some(a) = at.filter(|a| *a != from) {
            lines.push(line(arc(a, from, R), SLEW, 1.0));
        }
        lines.push(line(arc(from, to, R), colour, thickness));
        at = Some(to);
    }
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![SceneEntity {
            timestamp: Some(ts),
            frame_id: frames::HEAD.into(),
            id: id.into(),
            lines,
            ..Default::default()
        }],
    }
}

/// Points from `a` to `b` (pan/tilt degrees) on a sphere of radius `r`, one per degree.
fn arc(a: [f64; 2], b: [f64; 2], r: f64) -> Vec<[f64; 3]> {
    let n = ((b[0] - a[0]).hypot(b[1] - a[1]).ceil() as usize).clamp(1, 400);
    (0..=n)
        .map(|k| {
            let f = k as f64 / n as f64;
            along(a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f, r)
        })
        .collect()
}

fn line(points: Vec<[f64; 3]>, colour: [f64; 3], thickness: f64) -> LinePrimitive {
    LinePrimitive {
        r#type: line_primitive::Type::LineStrip as i32,
        pose: None,
        thickness,
        scale_invariant: true,
        points: points.into_iter().map(point).collect(),
        color: Some(rgba(colour, 1.0)),
        colors: Vec::new(),
        indices: Vec::new(),
    }
}

/// One RMLD beam, from the head to its range (or [`BEAM_DEFAULT_M`]), coloured by the
/// reading (blue 0 → red at 200 ppm·m and above); entity ids cycle so the latest
/// [`BEAMS_SHOWN`] stay on screen.
pub fn beam(ts: Timestamp, index: u32, r: &Reading) -> SceneUpdate {
    let end = along(r.pan_deg, r.tilt_deg, r.range_m.unwrap_or(BEAM_DEFAULT_M));
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![SceneEntity {
            timestamp: Some(ts),
            frame_id: frames::HEAD.into(),
            id: format!("beam/{}", index % BEAMS_SHOWN),
            lines: vec![line(vec![[0.0; 3], end], ramp(r.ppm_m / 200.0), 2.0)],
            ..Default::default()
        }],
    }
}

/// The gas image as rgb8 seen from the head (left = larger pan, top = larger tilt),
/// scaled to its largest excess; unobserved pixels dark grey.
pub fn gas_image(ts: Timestamp, g: &GasImage) -> RawImage {
    let max = g.max_excess().max(g.threshold_ppm_m).max(1e-9);
    let mut data = Vec::with_capacity(g.cols * g.rows * 3);
    for row in (0..g.rows).rev() {
        for col in (0..g.cols).rev() {
            let px = g.excess_ppm_m.get(row * g.cols + col).copied().flatten();
            let c = px.map_or([0.15; 3], |v| ramp(v / max));
            data.extend(c.map(|v| (v * 255.0).round() as u8));
        }
    }
    let width = u32::try_from(g.cols).unwrap_or(0);
    RawImage {
        timestamp: Some(ts),
        frame_id: frames::HEAD.into(),
        width,
        height: u32::try_from(g.rows).unwrap_or(0),
        encoding: "rgb8".into(),
        step: width.saturating_mul(3),
        data: data.into(),
    }
}

/// The leaks as numbered red spheres with their peak, where they were placed (else 5 m
/// along the peak's beam).
pub fn leak_markers(ts: Timestamp, leaks: &[Leak]) -> SceneUpdate {
    let entities = leaks
        .iter()
        .enumerate()
        .map(|(i, l)| {
            let p = l
                .position_m
                .unwrap_or_else(|| along(l.pan_deg, l.tilt_deg, BEAM_DEFAULT_M));
            let pose = Pose {
                position: Some(vec3(p)),
                orientation: Some(rotation([0.0, 0.0, 1.0], 0.0)),
            };
            SceneEntity {
                timestamp: Some(ts),
                frame_id: frames::HEAD.into(),
                id: format!("leak/{}", i + 1),
                spheres: vec![SpherePrimitive {
                    pose: Some(pose),
                    size: Some(vec3([0.25; 3])),
                    color: Some(rgba([1.0, 0.0, 0.0], 0.8)),
                }],
                texts: vec![TextPrimitive {
                    pose: Some(pose),
                    billboard: true,
                    font_size: 14.0,
                    scale_invariant: true,
                    color: Some(rgba([1.0, 1.0, 1.0], 1.0)),
                    text: format!("leak {}: {:.0} ppm·m", i + 1, l.peak_ppm_m),
                }],
                ..Default::default()
            }
        })
        .collect();
    SceneUpdate {
        deletions: Vec::new(),
        entities,
    }
}

fn log_line(ts: Timestamp, level: LogLevel, text: &str) -> Log {
    let level = match level {
        LogLevel::Info => log::Level::Info,
        LogLevel::Warning => log::Level::Warning,
        LogLevel::Error => log::Level::Error,
    };
    Log {
        timestamp: Some(ts),
        level: level as i32,
        message: text.into(),
        name: "apache-head".into(),
        file: String::new(),
        line: 0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_transform_tree_gives_the_pose_back_and_points_the_beam() {
        let head = HeadGeometry::default();
        let t = transforms(Timestamp::new(1, 0), &head, 12.5, -7.25);
        let p = pose_of(&t).unwrap();
        assert!(
            (p[0] - 12.5).abs() < 1e-9 && (p[1] + 7.25).abs() < 1e-9,
            "{p:?}"
        );
        // head→pan→tilt applied to the beam axis x is the planning direction.
        let rot = |q: Quaternion, v: [f64; 3]| {
            let n = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                q.w, q.x, q.y, q.z,
            ));
            let r = n * nalgebra::Vector3::new(v[0], v[1], v[2]);
            [r.x, r.y, r.z]
        };
        let q = |child: &str| {
            t.transforms
                .iter()
                .find(|f| f.child_frame_id == child)
                .unwrap()
                .rotation
                .unwrap()
        };
        let b = rot(q(frames::PAN), rot(q(frames::TILT), [1.0, 0.0, 0.0]));
        let d = direction(12.5, -7.25);
        for k in 0..3 {
            assert!((b[k] - d[k]).abs() < 1e-12, "{b:?} vs {d:?}");
        }
    }

    #[test]
    fn the_gas_image_has_one_rgb_pixel_per_cell() {
        let w = Window {
            pan_deg: [-3.0, 3.0],
            tilt_deg: [-2.0, 2.0],
        };
        let readings: Vec<Reading> = (0..35)
            .map(|k| {
                Reading::at(
                    k as f64 * 0.1,
                    -3.0 + (k % 7) as f64,
                    -2.0 + (k / 7) as f64,
                    8.0,
                )
            })
            .collect();
        let g = GasImage::build(&readings, &w, &PlannerConfig::default(), None);
        let img = gas_image(Timestamp::new(0, 0), &g);
        assert_eq!(img.width as usize, g.cols);
        assert_eq!(img.height as usize, g.rows);
        assert_eq!(img.data.len(), g.cols * g.rows * 3);
    }
}
