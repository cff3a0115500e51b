//! Gas image: RMLD readings splatted onto a pan/tilt image, background removed, hotspots
//! clustered into leaks localised at their peaks (and in 3-D through the depth grid).

use serde::{Deserialize, Serialize};

use super::{cloud::in_range, direction, DepthGrid, Label, PlannerConfig, Segmentation, Window};

/// One RMLD reading.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Reading {
    /// Time of the reading, s.
    pub time_s: f64,
    /// Beam pan, degrees.
    pub pan_deg: f64,
    /// Beam tilt, degrees.
    pub tilt_deg: f64,
    /// Path-integrated concentration, ppm·m.
    pub ppm_m: f64,
    /// Range of the co-aligned LRF at the reading's time, m (`None`: no return, or no LRF
    /// sample close enough in time). Absent from older journals.
    #[serde(default)]
    pub range_m: Option<f64>,
    /// The RMLD's status bits of the sample the reading came from (0 in older journals).
    #[serde(default)]
    pub rmld_status: u8,
    /// The RMLD's reflection (return signal) strength, percent 0..=100 (0 in older journals).
    #[serde(default)]
    pub reflection_pct: u8,
}

impl Reading {
    /// A reading with no context (no LRF range, status 0, reflection 0): what synthetic
    /// readings and older journals carry.
    pub fn at(time_s: f64, pan_deg: f64, tilt_deg: f64, ppm_m: f64) -> Self {
        Self {
            time_s,
            pan_deg,
            tilt_deg,
            ppm_m,
            range_m: None,
            rmld_status: 0,
            reflection_pct: 0,
        }
    }
}

/// A localised leak: one source (a cluster of significant readings, merged across the coarse
/// lines and the fine rasters flown around them).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Leak {
    /// Pan of the hotspot peak, degrees.
    pub pan_deg: f64,
    /// Tilt of the hotspot peak, degrees.
    pub tilt_deg: f64,
    /// Head-frame source position along the peak beam (see [`place_source`]); `None` when
    /// no depth is known or the position along the beam is ambiguous.
    pub position_m: Option<[f64; 3]>,
    /// Peak reading above background, ppm·m.
    pub peak_ppm_m: f64,
    /// Excess integrated over the source's pixels of the gas image, ppm·m·deg².
    #[serde(default)]
    pub integrated_ppm_m_deg2: f64,
    /// Evidence of the source, in σ of the noise model (see [`super::detect`]).
    #[serde(default)]
    pub significance_sigma: f64,
    /// Significant readings in the source.
    #[serde(default)]
    pub readings: usize,
    /// 1-σ uncertainty of `pan_deg`/`tilt_deg`, degrees.
    #[serde(default)]
    pub uncertainty_deg: f64,
    /// Where along the beam the source may be, `[near, far]` m from the head (`None`
    /// without depth).
    #[serde(default)]
    pub range_m: Option<[f64; 2]>,
    /// 1-σ uncertainty of `position_m` across the beam, m.
    #[serde(default)]
    pub position_sigma_m: Option<f64>,
    /// No surface or pipe within the footprint explains the source (only a plain wall or
    /// floor behind it): the gas may be anywhere in `range_m`, so `position_m` is `None`.
    #[serde(default)]
    pub ambiguous: bool,
}

/// Footprint-weighted pan/tilt gas image with background removed.
#[derive(Debug, Clone, PartialEq)]
pub struct GasImage {
    /// Pan of column 0, degrees.
    pub pan0_deg: f64,
    /// Tilt of row 0, degrees.
    pub tilt0_deg: f64,
    /// Pixel size, degrees.
    pub step_deg: f64,
    /// Columns.
    pub cols: usize,
    /// Rows (row 0 = lowest tilt).
    pub rows: usize,
    /// Weighted mean column above background per pixel, ppm·m (`None` = not observed).
    pub excess_ppm_m: Vec<Option<f64>>,
    /// Background used where no depth is known (median of the readings), ppm·m.
    pub background_ppm_m: f64,
    /// Leak threshold above a typical background (the leak z × σ at the median reading),
    /// ppm·m; the test itself is per reading, in σ.
    pub threshold_ppm_m: f64,
    /// z threshold of a significant reading (the trigger's false-alarm rate).
    pub alarm_z: f64,
    /// z threshold of a reported leak's evidence.
    pub leak_z: f64,
    leaks: Vec<Leak>,
}

/// Largest gas image accepted (pixels); the pixel size grows for larger windows.
const MAX_PIXELS: usize = 1_000_000;

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let m = v.len() / 2;
    v.select_nth_unstable_by(m, f64::total_cmp);
    Some(v[m])
}

/// Each reading moved to the middle of the sweep it integrated over.
///
/// The RMLD averages the column over its sample interval, and a reading is tagged with the
/// pose at the interval's end (its time stamp, as the daemon and the simulator both do), so
/// along a sweep the tag leads the beam's mean direction by half the step between readings:
/// 0.5° on a 10 °/s line at 10 Hz, 2° at 40 °/s. The stretch a reading swept is the
/// detector's (`spans`, from `detect::offline_span`: from the reading before on its line, a
/// line's first reading mirroring the step to the next); a reading alone on its line keeps
/// its tag.
fn integration_centres(
    readings: &[Reading],
    spans: &[Option<([f64; 2], [f64; 2])>],
) -> Vec<Reading> {
    readings
        .iter()
        .zip(spans)
        .map(|(r, span)| {
            let mut c = *r;
            if let Some((a, b)) = span {
                c.pan_deg = (a[0] + b[0]) / 2.0;
                c.tilt_deg = (a[1] + b[1]) / 2.0;
            }
            c
        })
        .collect()
}

/// Range at an angle from the depth grid: the nearest cell with a return within one cell.
pub fn range_at(depth: &DepthGrid, pan_deg: f64, tilt_deg: f64) -> Option<f64> {
    let (c, r) = depth.cell_of(pan_deg, tilt_deg)?;
    if let Some(x) = depth.get(c, r) {
        return Some(x);
    }
    let mut best: Option<(f64, f64)> = None;
    for dr in -1i64..=1 {
        for dc in -1i64..=1 {
            let (c2, r2) = (c as i64 + dc, r as i64 + dr);
            if c2 < 0 || r2 < 0 {
                continue;
            }
            if let Some(x) = depth.get(c2 as usize, r2 as usize) {
                let (p, t) = depth.angles(c2 as usize, r2 as usize);
                let d = (p - pan_deg).hypot(t - tilt_deg);
                if best.is_none_or(|b| d < b.0) {
                    best = Some((d, x));
                }
            }
        }
    }
    best.map(|b| b.1)
}

/// Where along a beam a source is put, and how sure that is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement {
    /// Range at which the source is put, m (`None` when ambiguous).
    pub range_m: Option<f64>,
    /// Ranges the source may lie in, `[near, far]` m.
    pub interval_m: [f64; 2],
    /// No surface or pipe within the footprint explains the source.
    pub ambiguous: bool,
}

/// Places a source seen at (pan, tilt) along its beam. The RMLD integrates along the whole
/// beam, so the depth at the peak is often the wall behind a plume. Among the depth cells
/// within the beam's full angle + 1° of the peak (the peak is only known to about a beam
/// width, and the LRF grid is 1° coarse):
/// - a surface labelled cylinder (gas-carrying equipment): the source is on its axis (surface
///   range + radius, radius capped at 0.15 m);
/// - else a structure (unclassified returns: boxes, flanges, clutter; or more than one
///   surface: an object in front of the wall, an edge): the source is on the nearest return;
/// - else only one plain surface (a wall or the floor) lies behind the source: nothing there
///   explains it, so it is `ambiguous`, anywhere from `cfg.min_range_m` to that surface.
///
/// `None` when no return lies near the peak.
pub fn place_source(
    depth: &DepthGrid,
    seg: &Segmentation,
    pan_deg: f64,
    tilt_deg: f64,
    beam_deg: f64,
    cfg: &PlannerConfig,
) -> Option<Placement> {
    let reach = beam_deg + 1.0;
    let step = depth.step_deg;
    if !(step.is_finite() && step > 0.0 && reach.is_finite()) {
        return None;
    }
    let near = |cell: usize| {
        let [p, t] = depth.layout().cell_angles(cell);
        (p - pan_deg).hypot(t - tilt_deg) <= reach + 1e-9
    };
    // (surface range, source range on the axis) of the nearest cylinder surface.
    let mut best_cyl: Option<(f64, f64)> = None;
    let mut nearest: Option<f64> = None;
    let mut farthest: Option<f64> = None;
    let mut labels: Vec<Label> = Vec::new();
    for (i, (&cell, p)) in seg.cells.iter().zip(&seg.points).enumerate() {
        if !near(cell) {
            continue;
        }
        let range = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
        if !in_range(range, cfg) {
            continue;
        }
        nearest = Some(nearest.map_or(range, |b: f64| b.min(range)));
        farthest = Some(farthest.map_or(range, |b: f64| b.max(range)));
        let label = seg.labels.get(i).copied().unwrap_or(Label::None);
        if !labels.contains(&label) {
            labels.push(label);
        }
        if let Label::Cylinder(k) = label {
            let radius = seg
                .cylinders
                .get(k)
                .map_or(0.0, |c| c.radius.clamp(0.0, 0.15));
            if best_cyl.is_none_or(|b| range < b.0) {
                best_cyl = Some((range, range + radius));
            }
        }
    }
    if let Some((surface, axis)) = best_cyl {
        return Some(Placement {
            range_m: Some(axis),
            interval_m: [surface, axis + (axis - surface)],
            ambiguous: false,
        });
    }
    let near_m = cfg.min_range_m.max(0.0);
    match (nearest, farthest) {
        (Some(n), Some(f)) => {
            let structure = labels.len() > 1 || labels.contains(&Label::None);
            Some(if structure {
                Placement {
                    range_m: Some(n),
                    interval_m: [n, f],
                    ambiguous: false,
                }
            } else {
                Placement {
                    range_m: None,
                    interval_m: [near_m.min(n), n],
                    ambiguous: true,
                }
            })
        }
        _ => range_at(depth, pan_deg, tilt_deg).map(|r| Placement {
            range_m: None,
            interval_m: [near_m.min(r), r],
            ambiguous: true,
        }),
    }
}

/// Sources found in scored readings, before localisation.
struct Cluster {
    members: Vec<usize>,
    evidence: f64,
}

/// Evidence of a cluster in σ: the best of its strongest reading, its strongest
/// neighbourhood score and the Stouffer sums of its k strongest readings (k ≤ 9, the
/// footprints a compact source can touch at the finest spacing).
fn evidence(members: &[usize], z: &[f64], nz: &[f64]) -> f64 {
    let mut zs: Vec<f64> = members.iter().map(|&i| z[i]).collect();
    zs.sort_by(|a, b| b.total_cmp(a));
    let mut best = members
        .iter()
        .map(|&i| nz[i])
        .fold(f64::NEG_INFINITY, f64::max);
    let mut sum = 0.0;
    for (k, v) in zs.iter().take(9).enumerate() {
        sum += v;
        best = best.max(sum / ((k + 1) as f64).sqrt());
    }
    best
}

/// Distance between two segments of the pan/tilt plane, degrees.
fn segment_distance(a: ([f64; 2], [f64; 2]), b: ([f64; 2], [f64; 2])) -> f64 {
    let point_seg = |p: [f64; 2], s: ([f64; 2], [f64; 2])| {
        let d = [s.1[0] - s.0[0], s.1[1] - s.0[1]];
        let l2 = d[0] * d[0] + d[1] * d[1];
        let t = if l2 > 0.0 {
            (((p[0] - s.0[0]) * d[0] + (p[1] - s.0[1]) * d[1]) / l2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        (p[0] - s.0[0] - t * d[0]).hypot(p[1] - s.0[1] - t * d[1])
    };
    let cross = |o: [f64; 2], p: [f64; 2], q: [f64; 2]| {
        (p[0] - o[0]) * (q[1] - o[1]) - (p[1] - o[1]) * (q[0] - o[0])
    };
    let (d1, d2) = (cross(a.0, a.1, b.0), cross(a.0, a.1, b.1));
    let (d3, d4) = (cross(b.0, b.1, a.0), cross(b.0, b.1, a.1));
    if d1 * d2 < 0.0 && d3 * d4 < 0.0 {
        return 0.0; // they cross
    }
    point_seg(a.0, b)
        .min(point_seg(a.1, b))
        .min(point_seg(b.0, a))
        .min(point_seg(b.1, a))
}

/// A dip between two peaks deeper than this fraction of the lower peak separates two sources.
const SPLIT_DIP: f64 = 0.75;

/// A dip must also be this many σ (of the reading at the dip) deep to separate sources, so
/// noise on one plume does not split it.
const SPLIT_SIGMA: f64 = 5.0;

/// Clusters of the significant readings: single linkage at `link_deg` between the
/// `stretches` they swept (a point for a short stretch), split at deep dips.
///
/// Readings join in decreasing excess (a watershed on the scattered readings, as in
/// persistence-based clustering): a reading that links two groups merges them unless both
/// groups' peaks stand well above it (by [`SPLIT_DIP`] of the lower peak and [`SPLIT_SIGMA`]
/// of its own σ), which is two plumes whose weak tails touch, not one plume. Faint tails of
/// two wide plumes add up to significant evidence far out, so linkage alone would make them
/// one source.
fn clusters(
    stretches: &[([f64; 2], [f64; 2])],
    significant: &[bool],
    excess: &[f64],
    sigma: &[f64],
    link_deg: f64,
) -> Vec<Vec<usize>> {
    let mut order: Vec<usize> = (0..stretches.len()).filter(|&i| significant[i]).collect();
    order.sort_by(|&a, &b| excess[b].total_cmp(&excess[a]).then(a.cmp(&b)));
    let half_len = |s: &([f64; 2], [f64; 2])| (s.1[0] - s.0[0]).hypot(s.1[1] - s.0[1]) / 2.0;
    let mid = |s: &([f64; 2], [f64; 2])| [(s.0[0] + s.1[0]) / 2.0, (s.0[1] + s.1[1]) / 2.0];
    let longest = order
        .iter()
        .map(|&i| half_len(&stretches[i]))
        .fold(0.0, f64::max);
    let mut idx = super::detect::Neighbours::new(link_deg);
    // Position in `order` of each indexed point, its group, and each group's parent and peak.
    let mut group_of: Vec<usize> = Vec::with_capacity(order.len());
    let mut parent: Vec<usize> = Vec::new();
    let mut peak: Vec<f64> = Vec::new();
    fn root(parent: &mut [usize], mut g: usize) -> usize {
        while parent[g] != g {
            parent[g] = parent[parent[g]];
            g = parent[g];
        }
        g
    }
    for &i in &order {
        let si = stretches[i];
        let p = mid(&si);
        // Linked when the stretches the two readings swept come within `link_deg`: a fast
        // line's reading saw its source anywhere along its stretch.
        let reach = link_deg + half_len(&si) + longest;
        let mut roots: Vec<usize> = idx
            .within(p, reach)
            .into_iter()
            .filter(|&k| segment_distance(si, stretches[order[k]]) <= link_deg)
            .map(|k| root(&mut parent, group_of[k]))
            .collect();
        roots.sort_unstable();
        roots.dedup();
        // The highest neighbouring group takes the reading.
        roots.sort_by(|&a, &b| peak[b].total_cmp(&peak[a]));
        let g = match roots.first() {
            Some(&g) => g,
            None => {
                parent.push(parent.len());
                peak.push(excess[i]);
                parent.len() - 1
            }
        };
        for &other in roots.iter().skip(1) {
            let lower = peak[other];
            let dip = lower - excess[i];
            let separate = dip > SPLIT_DIP * lower && dip > SPLIT_SIGMA * sigma[i];
            if !separate {
                parent[other] = g;
            }
        }
        idx.push(p);
        group_of.push(g);
    }
    let mut out: Vec<Vec<usize>> = Vec::new();
    let mut slot = vec![usize::MAX; parent.len()];
    for (k, &i) in order.iter().enumerate() {
        let g = root(&mut parent, group_of[k]);
        if slot[g] == usize::MAX {
            slot[g] = out.len();
            out.push(Vec::new());
        }
        out[slot[g]].push(i);
    }
    for m in &mut out {
        m.sort_unstable();
    }
    out.sort_by_key(|m| m[0]);
    out
}

impl GasImage {
    /// The image's angular layout.
    fn layout(&self) -> super::grid::AngleGrid {
        super::grid::AngleGrid {
            pan0_deg: self.pan0_deg,
            tilt0_deg: self.tilt0_deg,
            step_deg: self.step_deg,
            cols: self.cols,
            rows: self.rows,
        }
    }

    /// Builds the image: each reading is scored against its background and noise (see
    /// [`super::detect`]); its excess is splatted with a Gaussian footprint of the beam's
    /// full angle at the middle of the sweep it integrated over (see `integration_centres`).
    /// Readings that alarm (alone or with their neighbours) are linked into
    /// sources; a source whose evidence passes the leak threshold is a leak, placed along its
    /// beam by [`place_source`].
    ///
    /// ```
    /// use apache_analysis::planning::{GasImage, PlannerConfig, Reading, Window};
    /// let w = Window { pan_deg: [-5.0, 5.0], tilt_deg: [-5.0, 5.0] };
    /// let readings: Vec<Reading> = (0..121)
    ///     .map(|k| {
    ///         let (pan, tilt) = (-5.0 + (k % 11) as f64, -5.0 + (k / 11) as f64);
    ///         let ppm_m = if pan == 2.0 && tilt == 1.0 { 400.0 } else { 8.0 };
    ///         Reading::at(k as f64 * 0.1, pan, tilt, ppm_m)
    ///     })
    ///     .collect();
    /// let img = GasImage::build(&readings, &w, &PlannerConfig::default(), None);
    /// assert_eq!(img.leaks().len(), 1);
    /// // Lines at 10 °/s read at 10 Hz: the reading tagged at pan 2° swept from 1° to 2°.
    /// assert!((img.leaks()[0].pan_deg - 1.5).abs() < 0.3);
    /// ```
    pub fn build(
        readings: &[Reading],
        window: &Window,
        cfg: &PlannerConfig,
        depth: Option<&DepthGrid>,
    ) -> GasImage {
        let w = if window.validate().is_ok() {
            *window
        } else {
            Window {
                pan_deg: [0.0, 0.0],
                tilt_deg: [0.0, 0.0],
            }
        };
        let mut step = if cfg.gas_pixel_deg.is_finite() && cfg.gas_pixel_deg > 0.0 {
            cfg.gas_pixel_deg
        } else {
            0.25
        };
        let dims = |s: f64| {
            (
                ((w.pan_deg[1] - w.pan_deg[0]) / s).floor() as usize + 1,
                ((w.tilt_deg[1] - w.tilt_deg[0]) / s).floor() as usize + 1,
            )
        };
        while dims(step).0 * dims(step).1 > MAX_PIXELS {
            step *= 1.5;
        }
        let (cols, rows) = dims(step);
        let valid: Vec<&Reading> = readings
            .iter()
            .filter(|r| r.pan_deg.is_finite() && r.tilt_deg.is_finite() && r.ppm_m.is_finite())
            .collect();
        let background = median(valid.iter().map(|r| r.ppm_m).collect()).unwrap_or(0.0);
        let beam = if cfg.beam_full_angle_deg.is_finite() && cfg.beam_full_angle_deg > 0.0 {
            cfg.beam_full_angle_deg
        } else {
            1.05
        };
        let owned: Vec<Reading> = valid.iter().map(|r| **r).collect();
        // The stretch each reading swept (the detector's; `None` alone on its line).
        let spans: Vec<Option<([f64; 2], [f64; 2])>> = owned
            .iter()
            .enumerate()
            .map(|(i, r)| super::detect::offline_span(&owned, i, r))
            .collect();
        // Scored as tagged (the detector models each reading's sweep itself); imaged and
        // located where the beam pointed on average.
        let centred = integration_centres(&owned, &spans);
        let located: Vec<&Reading> = centred.iter().collect();
        // What links readings into sources: a reading whose stretch is longer than the link
        // distance (a fast line's, 2-4°) links along all of it, where its source may be; a
        // shorter one is its tag, as the link distance is set for.
        let link = cfg.detect.cluster_link_deg.max(0.0);
        let stretches: Vec<([f64; 2], [f64; 2])> = owned
            .iter()
            .zip(&spans)
            .map(|(r, span)| {
                let tag = [r.pan_deg, r.tilt_deg];
                span.filter(|(a, b)| (b[0] - a[0]).hypot(b[1] - a[1]) > link)
                    .unwrap_or((tag, tag))
            })
            .collect();
        let det = &cfg.detect;
        let scores = super::detect::score_all(det, &owned, depth, beam, cfg.ambient_ppm);
        let excess: Vec<f64> = scores.iter().map(|s| s.excess_ppm_m).collect();
        let z: Vec<f64> = scores
            .iter()
            .map(|s| if s.z.is_finite() { s.z } else { 0.0 })
            .collect();
        let nz = super::detect::neighbourhood_scores(&owned, &z, det.combine_radius_deg);
        // Full angle taken as the FWHM of a Gaussian footprint, truncated at the full angle.
        let sigma = beam / 2.355;
        let reach = beam;
        let mut wsum = vec![0.0; cols * rows];
        let mut vsum = vec![0.0; cols * rows];
        let k = (reach / step).ceil() as i64;
        for (r, &e) in located.iter().zip(&excess) {
            let c0 = ((r.pan_deg - w.pan_deg[0]) / step).round() as i64;
            let r0 = ((r.tilt_deg - w.tilt_deg[0]) / step).round() as i64;
            for dr in -k..=k {
                for dc in -k..=k {
                    let (c, rr) = (c0 + dc, r0 + dr);
                    if c < 0 || rr < 0 || c >= cols as i64 || rr >= rows as i64 {
                        continue;
                    }
                    let p = w.pan_deg[0] + c as f64 * step - r.pan_deg;
                    let t = w.tilt_deg[0] + rr as f64 * step - r.tilt_deg;
                    let d2 = p * p + t * t;
                    if d2 > reach * reach {
                        continue;
                    }
                    let wt = (-0.5 * d2 / (sigma * sigma)).exp();
                    let i = rr as usize * cols + c as usize;
                    wsum[i] += wt;
                    vsum[i] += wt * e;
                }
            }
        }
        let excess_ppm_m: Vec<Option<f64>> = wsum
            .iter()
            .zip(&vsum)
            .map(|(&ws, &vs)| (ws > 1e-3).then(|| vs / ws))
            .collect();
        let alarm_z = det.alarm_z();
        let leak_z = det.leak_z();
        let typical_sigma = det.sigma(background);
        let mut img = GasImage {
            pan0_deg: w.pan_deg[0],
            tilt0_deg: w.tilt_deg[0],
            step_deg: step,
            cols,
            rows,
            excess_ppm_m,
            background_ppm_m: background,
            threshold_ppm_m: leak_z * typical_sigma,
            alarm_z,
            leak_z,
            leaks: Vec::new(),
        };
        let significant: Vec<bool> = z
            .iter()
            .zip(&nz)
            .map(|(&a, &b)| a > alarm_z || b > alarm_z)
            .collect();
        let sigmas: Vec<f64> = scores.iter().map(|s| s.sigma_ppm_m).collect();
        let found: Vec<Cluster> = clusters(&stretches, &significant, &excess, &sigmas, link)
            .into_iter()
            .map(|members| Cluster {
                evidence: evidence(&members, &z, &nz),
                members,
            })
            .filter(|c| c.evidence >= leak_z)
            .collect();
        // Segment the depth grid once (only when there is a source) so sources can be put on
        // gas-carrying equipment rather than the wall behind the plume.
        let seg = depth.filter(|_| !found.is_empty()).map(|d| {
            let cloud = super::cloud_from_grid(d, cfg);
            (cloud.points.is_empty())
                .then(Segmentation::default)
                .unwrap_or_else(|| super::segment_cloud(&cloud, d, cfg))
        });
        img.leaks = img.localise(
            &found,
            &located,
            &excess,
            depth.zip(seg.as_ref()),
            beam,
            cfg,
        );
        img
    }

    fn localise(
        &self,
        found: &[Cluster],
        readings: &[&Reading],
        excess: &[f64],
        depth: Option<(&DepthGrid, &Segmentation)>,
        beam_deg: f64,
        cfg: &PlannerConfig,
    ) -> Vec<Leak> {
        // Pixels of the image belong to the first source with a member within a beam width.
        let mut owner = vec![usize::MAX; self.cols * self.rows];
        let k = (beam_deg / self.step_deg).ceil() as i64;
        for (id, c) in found.iter().enumerate() {
            for &m in &c.members {
                let r = readings[m];
                let Some(center) = self.layout().index_of(r.pan_deg, r.tilt_deg) else {
                    continue;
                };
                let (c0, r0) = ((center % self.cols) as i64, (center / self.cols) as i64);
                for dr in -k..=k {
                    for dc in -k..=k {
                        let (cc, rr) = (c0 + dc, r0 + dr);
                        if cc < 0 || rr < 0 || cc >= self.cols as i64 || rr >= self.rows as i64 {
                            continue;
                        }
                        let i = rr as usize * self.cols + cc as usize;
                        let [p, t] = self.layout().cell_angles(i);
                        if owner[i] == usize::MAX
                            && (p - r.pan_deg).hypot(t - r.tilt_deg) <= beam_deg + 1e-9
                        {
                            owner[i] = id;
                        }
                    }
                }
            }
        }
        let mut integrated = vec![0.0; found.len()];
        for (i, &o) in owner.iter().enumerate() {
            if let (Some(sum), Some(e)) = (integrated.get_mut(o), self.excess_ppm_m[i]) {
                *sum += e.max(0.0) * self.step_deg * self.step_deg;
            }
        }
        let beam_sigma = beam_deg / 2.355;
        let mut leaks = Vec::new();
        for (c, &integrated) in found.iter().zip(&integrated) {
            let peak_val = c
                .members
                .iter()
                .map(|&m| excess[m])
                .fold(f64::NEG_INFINITY, f64::max);
            // Location: excess-weighted centroid of the strong readings (beam positions are
            // exact; the splatted image is flat between sparse lines, so its argmax is not).
            let strong: Vec<(f64, f64, f64)> = c
                .members
                .iter()
                .filter(|&&m| excess[m] >= 0.5 * peak_val)
                .map(|&m| (readings[m].pan_deg, readings[m].tilt_deg, excess[m]))
                .collect();
            let wsum: f64 = strong.iter().map(|m| m.2).sum();
            if wsum.is_nan() || wsum <= 0.0 {
                continue;
            }
            let pan = strong.iter().map(|m| m.0 * m.2).sum::<f64>() / wsum;
            let tilt = strong.iter().map(|m| m.1 * m.2).sum::<f64>() / wsum;
            let var = strong
                .iter()
                .map(|m| m.2 * ((m.0 - pan).powi(2) + (m.1 - tilt).powi(2)))
                .sum::<f64>()
                / wsum;
            let uncertainty_deg = ((var + beam_sigma * beam_sigma) / strong.len() as f64).sqrt();
            let placement =
                depth.and_then(|(d, seg)| place_source(d, seg, pan, tilt, beam_deg, cfg));
            let dv = direction(pan, tilt);
            let position_m = placement
                .and_then(|p| p.range_m)
                .map(|range| [dv[0] * range, dv[1] * range, dv[2] * range]);
            let position_sigma_m = placement
                .and_then(|p| p.range_m)
                .map(|range| range * uncertainty_deg.to_radians());
            leaks.push(Leak {
                pan_deg: pan,
                tilt_deg: tilt,
                position_m,
                peak_ppm_m: peak_val,
                integrated_ppm_m_deg2: integrated,
                significance_sigma: c.evidence,
                readings: c.members.len(),
                uncertainty_deg,
                range_m: placement.map(|p| p.interval_m),
                position_sigma_m,
                ambiguous: placement.is_none_or(|p| p.ambiguous),
            });
        }
        leaks.sort_by(|a, b| b.peak_ppm_m.total_cmp(&a.peak_ppm_m));
        leaks
    }

    /// The leaks found, strongest first.
    pub fn leaks(&self) -> &[Leak] {
        &self.leaks
    }

    /// Largest excess in the image (0 when empty).
    pub fn max_excess(&self) -> f64 {
        self.excess_ppm_m
            .iter()
            .flatten()
            .fold(0.0f64, |a, &b| a.max(b))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// One line across a compact source at pan 1.3°: each reading integrates over the
    /// stretch its 10 Hz interval swept (as the RMLD does) and is tagged at its end. The
    /// leak sits on the source whichever way the line runs; the tags alone lead it.
    #[test]
    fn a_swept_reading_is_located_where_it_integrated() {
        let (source, half) = (1.3, 0.525);
        let w = Window {
            pan_deg: [-5.0, 5.0],
            tilt_deg: [-3.0, 3.0],
        };
        for dir in [1.0, -1.0] {
            let readings: Vec<Reading> = (0..=20)
                .map(|k| {
                    // 5 °/s at 10 Hz: 0.5° per reading, tagged at the interval's end.
                    let end = dir * (-5.0 + 0.5 * k as f64);
                    let start = end - dir * 0.5;
                    let (lo, hi) = (start.min(end), start.max(end));
                    let cover = (hi.min(source + half) - lo.max(source - half)).max(0.0) / 0.5;
                    Reading::at(k as f64 * 0.1, end, 0.0, 8.0 + 600.0 * cover)
                })
                .collect();
            let img = GasImage::build(&readings, &w, &PlannerConfig::default(), None);
            assert_eq!(img.leaks().len(), 1, "{:?}", img.leaks());
            let pan = img.leaks()[0].pan_deg;
            assert!(
                (pan - source).abs() < 0.2,
                "direction {dir}: leak at {pan:.2}°"
            );
        }
    }

    /// A compact source on the boundary of two readings of a 40 °/s line (4° of sweep each):
    /// both read its gas, their tags are 4° apart, beyond the link distance, but the
    /// stretches they swept meet at the source: one leak, not two.
    #[test]
    fn a_fast_lines_readings_link_along_their_stretches() {
        let w = Window {
            pan_deg: [-20.0, 20.0],
            tilt_deg: [-3.0, 3.0],
        };
        let (source, half) = (0.1, 0.525);
        let readings: Vec<Reading> = (0..=10)
            .map(|k| {
                let end = -20.0 + 4.0 * k as f64;
                let (lo, hi) = (end - 4.0, end);
                let cover = (hi.min(source + half) - lo.max(source - half)).max(0.0) / 4.0;
                Reading::at(k as f64 * 0.1, end, 0.0, 8.0 + 4000.0 * cover)
            })
            .collect();
        let img = GasImage::build(&readings, &w, &PlannerConfig::default(), None);
        assert_eq!(img.leaks().len(), 1, "{:?}", img.leaks());
        assert!(
            (img.leaks()[0].pan_deg - source).abs() < 1.5,
            "{:?}",
            img.leaks()
        );
    }

    /// Standard normal draws (Box-Muller).
    fn normal(rng: &mut ChaCha8Rng) -> f64 {
        let u: f64 = rng.random_range(1e-12..1.0);
        let v: f64 = rng.random_range(0.0..1.0);
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }

    /// Readings of a boustrophedon at `spacing` (1 sample per `spacing` along the lines)
    /// over a flat scene at 4 m with ambient 1.9 ppm, noise of the RMLD model, plus `gas`.
    fn scan(w: &Window, spacing: f64, seed: u64, gas: impl Fn(f64, f64) -> f64) -> Vec<Reading> {
        let cfg = PlannerConfig::default();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut out = Vec::new();
        let mut tilt = w.tilt_deg[0];
        while tilt <= w.tilt_deg[1] + 1e-9 {
            let mut pan = w.pan_deg[0];
            while pan <= w.pan_deg[1] + 1e-9 {
                let c = 1.9 * 4.0 + gas(pan, tilt);
                out.push(Reading::at(
                    out.len() as f64 * 0.1,
                    pan,
                    tilt,
                    c + cfg.detect.sigma(c) * normal(&mut rng),
                ));
                pan += spacing;
            }
            tilt += spacing;
        }
        out
    }

    fn flat(w: &Window) -> DepthGrid {
        let mut depth = DepthGrid::for_window(w, 1.0);
        for r in depth.ranges_m.iter_mut() {
            *r = Some(4.0);
        }
        depth
    }

    const W: Window = Window {
        pan_deg: [-10.0, 10.0],
        tilt_deg: [-5.0, 5.0],
    };

    #[test]
    fn one_hotspot_one_leak_at_its_peak() {
        let depth = flat(&W);
        let cfg = PlannerConfig::default();
        let readings = scan(&W, 0.5, 1, |pan, tilt| {
            800.0 * (-((pan - 3.0).powi(2) + (tilt - 1.0).powi(2)) / 2.0).exp()
        });
        let img = GasImage::build(&readings, &W, &cfg, Some(&depth));
        assert_eq!(img.leaks().len(), 1, "{:?}", img.leaks());
        let l = img.leaks()[0];
        assert!(
            (l.pan_deg - 3.0).abs() < 0.3 && (l.tilt_deg - 1.0).abs() < 0.3,
            "{l:?}"
        );
        assert!((l.peak_ppm_m - 800.0).abs() < 60.0, "{l:?}");
        assert!(l.significance_sigma > 10.0 && l.readings > 4, "{l:?}");
        // ∫ 800 exp(-d²/2) dA = 800 · 2π deg² (the image is cut at 5° tilt, little lost).
        let want = 800.0 * std::f64::consts::TAU;
        assert!((l.integrated_ppm_m_deg2 / want - 1.0).abs() < 0.25, "{l:?}");
        // Only a flat wall behind the plume: nothing explains where along the beam it is.
        assert!(l.ambiguous && l.position_m.is_none(), "{l:?}");
        let [near, far] = l.range_m.unwrap();
        assert!((near - cfg.min_range_m).abs() < 1e-9 && (far - 4.0).abs() < 0.2);
    }

    #[test]
    fn gas_free_scans_give_no_leak() {
        let depth = flat(&W);
        let cfg = PlannerConfig::default();
        for seed in 0..20 {
            let readings = scan(&W, 0.5, seed, |_, _| 0.0);
            let img = GasImage::build(&readings, &W, &cfg, Some(&depth));
            assert!(img.leaks().is_empty(), "seed {seed}: {:?}", img.leaks());
            // Without depth the median of the readings is the background.
            let img = GasImage::build(&readings, &W, &cfg, None);
            assert!(img.leaks().is_empty(), "seed {seed}: {:?}", img.leaks());
        }
    }

    #[test]
    fn two_plumes_stay_two_and_one_coarse_plume_stays_one() {
        let depth = flat(&W);
        let cfg = PlannerConfig::default();
        let blob = |p0: f64, t0: f64, pan: f64, tilt: f64| {
            300.0 * (-((pan - p0).powi(2) + (tilt - t0).powi(2)) / (2.0 * 0.8f64.powi(2))).exp()
        };
        let two = scan(&W, 1.0, 2, |p, t| {
            blob(-5.0, 0.0, p, t) + blob(5.0, 0.0, p, t)
        });
        assert_eq!(
            GasImage::build(&two, &W, &cfg, Some(&depth)).leaks().len(),
            2
        );
        // A wide plume over 2° lines: many separate hot readings, one source.
        let wide = scan(&W, 2.0, 3, |p, t| {
            60.0 * (-((p - 1.0).powi(2) + t.powi(2)) / (2.0 * 2.5f64.powi(2))).exp()
        });
        let leaks = GasImage::build(&wide, &W, &cfg, Some(&depth))
            .leaks()
            .to_vec();
        assert_eq!(leaks.len(), 1, "{leaks:?}");
    }

    #[test]
    fn two_close_wide_plumes_stay_two() {
        // Noise-free dense readings (0.1° along, 0.5° across): the faint tails between the two
        // plumes add up to significant neighbourhood evidence all the way across, so linkage
        // alone makes one source of them.
        let depth = flat(&W);
        let cfg = PlannerConfig::default();
        let blob = |pan: f64, tilt: f64, p0: f64, t0: f64, a: f64, s: f64| {
            a * (-((pan - p0).powi(2) + (tilt - t0).powi(2)) / (2.0 * s * s)).exp()
        };
        let mut readings = Vec::new();
        for k in 0..=20 {
            let tilt = -5.0 + 0.5 * k as f64;
            for j in 0..=200 {
                let pan = -10.0 + j as f64 * 0.1;
                let c = 1.9 * 4.0
                    + blob(pan, tilt, 5.0, 1.0, 1500.0, 1.0)
                    + blob(pan, tilt, -5.0, -2.0, 600.0, 1.0);
                readings.push(Reading::at(readings.len() as f64 * 0.01, pan, tilt, c));
            }
        }
        let leaks = GasImage::build(&readings, &W, &cfg, Some(&depth))
            .leaks()
            .to_vec();
        assert_eq!(leaks.len(), 2, "{leaks:?}");
        assert!((leaks[0].pan_deg - 5.0).abs() < 0.3 && (leaks[0].tilt_deg - 1.0).abs() < 0.3);
        assert!((leaks[1].pan_deg + 5.0).abs() < 0.3 && (leaks[1].tilt_deg + 2.0).abs() < 0.3);
        // Closer still, wider, with noise, on the 1° raster: a clear valley between them.
        for seed in 0..5 {
            let two = scan(&W, 1.0, 10 + seed, |p, t| {
                blob(p, t, -3.5, 0.0, 400.0, 1.3) + blob(p, t, 3.5, 0.0, 250.0, 1.3)
            });
            let leaks = GasImage::build(&two, &W, &cfg, Some(&depth))
                .leaks()
                .to_vec();
            assert_eq!(leaks.len(), 2, "seed {seed}: {leaks:?}");
        }
    }

    #[test]
    fn a_source_on_a_pipe_is_placed_a_plume_in_free_air_is_ambiguous() {
        let w = Window {
            pan_deg: [-25.0, 25.0],
            tilt_deg: [-25.0, 25.0],
        };
        let depth =
            super::super::synthetic::scan(&super::super::synthetic::paper_lab(), &w, 1.0, 0.002, 1);
        let cfg = PlannerConfig::default();
        let cloud = super::super::cloud_from_grid(&depth, &cfg);
        let seg = super::super::segment_cloud(&cloud, &depth, &cfg);
        // Find a pipe cell and a cell of the bare wall (only plane points around it).
        let mut pipe = None;
        for (i, l) in seg.labels.iter().enumerate() {
            if matches!(l, Label::Cylinder(_)) {
                pipe = Some(depth.layout().cell_angles(seg.cells[i]));
                break;
            }
        }
        let [pp, pt] = pipe.expect("paper-lab has pipes");
        let on_pipe = place_source(&depth, &seg, pp, pt, 1.05, &cfg).unwrap();
        assert!(
            !on_pipe.ambiguous && on_pipe.range_m.is_some(),
            "{on_pipe:?}"
        );
        let bare = (0..seg.cells.len()).find_map(|i| {
            let [p, t] = depth.layout().cell_angles(seg.cells[i]);
            let all_one_plane = seg.cells.iter().zip(&seg.labels).all(|(&c, l)| {
                let [p2, t2] = depth.layout().cell_angles(c);
                (p2 - p).hypot(t2 - t) > 2.5 || *l == seg.labels[i]
            });
            (matches!(seg.labels[i], Label::Plane(_)) && all_one_plane).then_some([p, t])
        });
        let [bp, bt] = bare.expect("a bare stretch of wall or floor");
        let free = place_source(&depth, &seg, bp, bt, 1.05, &cfg).unwrap();
        assert!(free.ambiguous && free.range_m.is_none(), "{free:?}");
        assert!(free.interval_m[0] < free.interval_m[1]);
    }
}
