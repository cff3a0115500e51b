//! PLY point clouds: reader (ascii, binary little- and big-endian, vertex x/y/z of any numeric
//! type, other properties and elements skipped) and the labelled-cloud writer (per-vertex
//! colour by risk, so CloudCompare and Open3D show it coloured, plus label and risk).
//!
//! The reader never panics: truncated or malformed files give a [`PlyError`]. Every count the
//! header declares is bounded by what the body can hold before anything is allocated or
//! looped over: a binary element of `n` items of at least `b` bytes needs `n · b` bytes, an
//! ascii item at least two bytes per property (a digit and a separator), and an element
//! without properties may not declare items at all.

use std::io::Write;
use std::path::Path;

use super::{Label, RiskPlan};

/// Errors reading a PLY file.
#[derive(Debug, thiserror::Error)]
pub enum PlyError {
    /// The file could not be read or written.
    #[error("i/o error: {0}")]
    Io(#[from] std::io::Error),
    /// The first line is not `ply`.
    #[error("not a PLY file (missing 'ply' magic)")]
    NotPly,
    /// A header line could not be understood.
    #[error("bad PLY header line {line}: {text}")]
    BadHeader {
        /// 1-based header line.
        line: usize,
        /// The offending text.
        text: String,
    },
    /// The format is not ascii, binary_little_endian or binary_big_endian.
    #[error("unsupported PLY format {0}")]
    UnsupportedFormat(String),
    /// No vertex element with x, y and z.
    #[error("PLY has no vertex element with x, y, z properties")]
    NoVertices,
    /// The body ended before all declared elements were read.
    #[error("PLY body truncated in element {element} at item {index}")]
    Truncated {
        /// Element name.
        element: String,
        /// Item index.
        index: usize,
    },
    /// An element declares more items than the rest of the file can hold.
    #[error("PLY element {element} declares {count} items: {message}")]
    TooLarge {
        /// Element name.
        element: String,
        /// The declared count.
        count: usize,
        /// Why it cannot be.
        message: String,
    },
    /// An ascii value did not parse.
    #[error("bad ascii value {value:?} in element {element} item {index}")]
    BadValue {
        /// Element name.
        element: String,
        /// Item index.
        index: usize,
        /// The token.
        value: String,
    },
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Ty {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Ty {
    fn parse(s: &str) -> Option<Ty> {
        Some(match s {
            "char" | "int8" => Ty::I8,
            "uchar" | "uint8" => Ty::U8,
            "short" | "int16" => Ty::I16,
            "ushort" | "uint16" => Ty::U16,
            "int" | "int32" => Ty::I32,
            "uint" | "uint32" => Ty::U32,
            "float" | "float32" => Ty::F32,
            "double" | "float64" => Ty::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Ty::I8 | Ty::U8 => 1,
            Ty::I16 | Ty::U16 => 2,
            Ty::I32 | Ty::U32 | Ty::F32 => 4,
            Ty::F64 => 8,
        }
    }

    /// The value at the start of `b` (at least [`Ty::size`] bytes), in the file's byte order.
    fn read(self, b: &[u8], big: bool) -> f64 {
        if big {
            let mut r = [0u8; 8];
            let n = self.size();
            for (k, x) in b[..n].iter().rev().enumerate() {
                r[k] = *x;
            }
            return self.read_le(&r);
        }
        self.read_le(b)
    }

    fn read_le(self, b: &[u8]) -> f64 {
        match self {
            Ty::I8 => b[0] as i8 as f64,
            Ty::U8 => b[0] as f64,
            Ty::I16 => i16::from_le_bytes([b[0], b[1]]) as f64,
            Ty::U16 => u16::from_le_bytes([b[0], b[1]]) as f64,
            Ty::I32 => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Ty::U32 => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Ty::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Ty::F64 => f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]),
        }
    }
}

#[derive(Debug, Clone)]
enum Prop {
    Scalar(String, Ty),
    List(Ty, Ty),
}

#[derive(Debug, Clone)]
struct Element {
    name: String,
    count: usize,
    props: Vec<Prop>,
}

/// Checks every element's count against the `body` bytes (see the module docs).
fn check_counts(elements: &[Element], binary: bool, body: usize) -> Result<(), PlyError> {
    let mut need: usize = 0;
    for el in elements {
        let too_large = |message: String| PlyError::TooLarge {
            element: el.name.clone(),
            count: el.count,
            message,
        };
        if el.count == 0 {
            continue;
        }
        if el.props.is_empty() {
            return Err(too_large(
                "an element without properties holds no items".into(),
            ));
        }
        // Least bytes one item takes: its scalars and list counts (empty lists).
        let per_item: usize = if binary {
            el.props
                .iter()
                .map(|p| match p {
                    Prop::Scalar(_, t) | Prop::List(t, _) => t.size(),
                })
                .sum()
        } else {
            2 * el.props.len()
        };
        need = el
            .count
            .checked_mul(per_item)
            .and_then(|n| need.checked_add(n))
            .ok_or_else(|| too_large("more than any file can hold".into()))?;
        // The last ascii token may end the file without a separator.
        let room = if binary { body } else { body.saturating_add(1) };
        if need > room {
            return Err(too_large(format!(
                "the body is truncated or the count is wrong: it needs at least {need} bytes but has {body}"
            )));
        }
    }
    Ok(())
}

/// Reads the vertex positions of a PLY file.
pub fn read_ply(path: &Path) -> Result<Vec<[f64; 3]>, PlyError> {
    parse_ply(&std::fs::read(path)?)
}

/// Parses PLY bytes into vertex positions.
pub fn parse_ply(data: &[u8]) -> Result<Vec<[f64; 3]>, PlyError> {
    // Header: lines up to "end_header\n".
    let mut pos = 0;
    let mut lines = Vec::new();
    loop {
        let Some(nl) = data[pos..].iter().position(|&b| b == b'\n') else {
            return Err(if lines.is_empty() {
                PlyError::NotPly
            } else {
                PlyError::BadHeader {
                    line: lines.len() + 1,
                    text: "missing end_header".into(),
                }
            });
        };
        let line = String::from_utf8_lossy(&data[pos..pos + nl])
            .trim_end_matches('\r')
            .trim()
            .to_string();
        pos += nl + 1;
        let end = line == "end_header";
        if lines.is_empty() && line != "ply" {
            return Err(PlyError::NotPly);
        }
        lines.push(line);
        if end {
            break;
        }
        if lines.len() > 10_000 {
            return Err(PlyError::BadHeader {
                line: lines.len(),
                text: "header too long".into(),
            });
        }
    }
    if lines.first().map(String::as_str) != Some("ply") {
        return Err(PlyError::NotPly);
    }
    let mut binary = None;
    let mut big = false;
    let mut elements: Vec<Element> = Vec::new();
    for (i, line) in lines.iter().enumerate().skip(1) {
        let bad = || PlyError::BadHeader {
            line: i + 1,
            text: line.clone(),
        };
        let tok: Vec<&str> = line.split_whitespace().collect();
        match tok.first().copied() {
            Some("format") => {
                binary = Some(match tok.get(1).copied() {
                    Some("ascii") => false,
                    Some("binary_little_endian") => true,
                    Some("binary_big_endian") => {
                        big = true;
                        true
                    }
                    Some(f) => return Err(PlyError::UnsupportedFormat(f.to_string())),
                    None => return Err(bad()),
                });
            }
            Some("element") => {
                let (Some(name), Some(count)) = (tok.get(1), tok.get(2)) else {
                    return Err(bad());
                };
                let count: usize = count.parse().map_err(|_| bad())?;
                elements.push(Element {
                    name: name.to_string(),
                    count,
                    props: Vec::new(),
                });
            }
            Some("property") => {
                let el = elements.last_mut().ok_or_else(bad)?;
                if tok.get(1) == Some(&"list") {
                    let (Some(c), Some(t)) = (
                        tok.get(2).and_then(|s| Ty::parse(s)),
                        tok.get(3).and_then(|s| Ty::parse(s)),
                    ) else {
                        return Err(bad());
                    };
                    el.props.push(Prop::List(c, t));
                } else {
                    let (Some(t), Some(name)) = (tok.get(1).and_then(|s| Ty::parse(s)), tok.get(2))
                    else {
                        return Err(bad());
                    };
                    el.props.push(Prop::Scalar(name.to_string(), t));
                }
            }
            Some("comment") | Some("obj_info") | Some("end_header") | None => {}
            Some(_) => return Err(bad()),
        }
    }
    let binary = binary.ok_or(PlyError::BadHeader {
        line: 2,
        text: "missing format line".into(),
    })?;
    let vi = elements
        .iter()
        .position(|e| {
            e.name == "vertex"
                && ["x", "y", "z"].iter().all(|n| {
                    e.props
                        .iter()
                        .any(|p| matches!(p, Prop::Scalar(s, _) if s == n))
                })
        })
        .ok_or(PlyError::NoVertices)?;
    let xyz_idx: Vec<usize> = ["x", "y", "z"]
        .iter()
        .map(|n| {
            elements[vi]
                .props
                .iter()
                .position(|p| matches!(p, Prop::Scalar(s, _) if s == n))
                .unwrap_or(0)
        })
        .collect();
    let body = &data[pos..];
    check_counts(&elements, binary, body.len())?;
    let mut out = Vec::with_capacity(elements[vi].count.min(body.len() / 3 + 1));
    if binary {
        let mut off = 0;
        for (ei, el) in elements.iter().enumerate() {
            for index in 0..el.count {
                let trunc = || PlyError::Truncated {
                    element: el.name.clone(),
                    index,
                };
                let mut vals = [0.0f64; 3];
                for (pi, p) in el.props.iter().enumerate() {
                    match p {
                        Prop::Scalar(_, t) => {
                            let b = body.get(off..off + t.size()).ok_or_else(trunc)?;
                            if ei == vi {
                                if let Some(k) = xyz_idx.iter().position(|&x| x == pi) {
                                    vals[k] = t.read(b, big);
                                }
                            }
                            off += t.size();
                        }
                        Prop::List(ct, it) => {
                            let b = body.get(off..off + ct.size()).ok_or_else(trunc)?;
                            let n = ct.read(b, big);
                            if !(0.0..1e7).contains(&n) {
                                return Err(trunc());
                            }
                            off += ct.size() + n as usize * it.size();
                            if off > body.len() {
                                return Err(trunc());
                            }
                        }
                    }
                }
                if ei == vi {
                    out.push(vals);
                }
            }
        }
    } else {
        let text = String::from_utf8_lossy(body);
        let mut toks = text.split_whitespace();
        for (ei, el) in elements.iter().enumerate() {
            for index in 0..el.count {
                let mut vals = [0.0f64; 3];
                let mut next = |what: &str| -> Result<f64, PlyError> {
                    let t = toks.next().ok_or_else(|| PlyError::Truncated {
                        element: el.name.clone(),
                        index,
                    })?;
                    t.parse::<f64>().map_err(|_| PlyError::BadValue {
                        element: el.name.clone(),
                        index,
                        value: format!("{t} ({what})"),
                    })
                };
                for (pi, p) in el.props.iter().enumerate() {
                    match p {
                        Prop::Scalar(name, _) => {
                            let x = next(name)?;
                            if ei == vi {
                                if let Some(k) = xyz_idx.iter().position(|&q| q == pi) {
                                    vals[k] = x;
                                }
                            }
                        }
                        Prop::List(..) => {
                            let n = next("list count")?;
                            if !(0.0..1e7).contains(&n) {
                                return Err(PlyError::BadValue {
                                    element: el.name.clone(),
                                    index,
                                    value: n.to_string(),
                                });
                            }
                            for _ in 0..n as usize {
                                next("list item")?;
                            }
                        }
                    }
                }
                if ei == vi {
                    out.push(vals);
                }
            }
        }
    }
    Ok(out)
}

/// Display colour of a risk level in the labelled cloud: high red, medium amber, low green,
/// out grey.
pub fn risk_colour(risk: super::Risk) -> [u8; 3] {
    match risk {
        super::Risk::High => [220, 40, 30],
        super::Risk::Medium => [240, 170, 0],
        super::Risk::Low => [40, 160, 70],
        super::Risk::Out => [128, 128, 128],
    }
}

/// Writes the segmented cloud as ascii PLY with per-vertex `red`, `green`, `blue` (uchar, the
/// risk's [`risk_colour`], so viewers show it coloured), `label` (plane i -> i, cylinder j ->
/// planes + j, none -> -1) and `risk` (0 out, 1 low, 2 medium, 3 high) properties.
pub fn write_labelled_ply(path: &Path, rp: &RiskPlan) -> std::io::Result<()> {
    let seg = &rp.segmentation;
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(
        f,
        "ply\nformat ascii 1.0\ncomment apache-head plan: labelled cloud"
    )?;
    writeln!(
        f,
        "comment label: plane i = i, cylinder j = {} + j, none = -1",
        seg.planes.len()
    )?;
    writeln!(
        f,
        "comment colour: risk high red, medium amber, low green, out grey"
    )?;
    writeln!(f, "element vertex {}", seg.points.len())?;
    writeln!(f, "property float x\nproperty float y\nproperty float z")?;
    writeln!(
        f,
        "property uchar red\nproperty uchar green\nproperty uchar blue"
    )?;
    writeln!(f, "property int label\nproperty uchar risk\nend_header")?;
    for (i, p) in seg.points.iter().enumerate() {
        let label = match seg.labels.get(i).copied().unwrap_or(Label::None) {
            Label::Plane(k) => k as i64,
            Label::Cylinder(k) => (seg.planes.len() + k) as i64,
            Label::None => -1,
        };
        let risk = seg
            .cells
            .get(i)
            .and_then(|&c| rp.risk_map.cells.get(c))
            .copied()
            .unwrap_or_default();
        let [r, g, b] = risk_colour(risk);
        writeln!(
            f,
            "{} {} {} {r} {g} {b} {label} {}",
            p[0] as f32,
            p[1] as f32,
            p[2] as f32,
            risk.code()
        )?;
    }
    f.flush()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ascii_and_binary_agree() {
        let ascii = b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n1 2 3 255\n4 5 6 0\n3 0 1 1\n";
        let a = parse_ply(ascii).unwrap();
        assert_eq!(a, vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
        let mut bin = b"ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty double x\nproperty float y\nproperty float z\nend_header\n".to_vec();
        for p in &a {
            bin.extend_from_slice(&p[0].to_le_bytes());
            bin.extend_from_slice(&(p[1] as f32).to_le_bytes());
            bin.extend_from_slice(&(p[2] as f32).to_le_bytes());
        }
        assert_eq!(parse_ply(&bin).unwrap(), a);
        let mut short = bin.clone();
        short.truncate(bin.len() - 3);
        // The header's count alone shows the body is too short.
        assert!(matches!(parse_ply(&short), Err(PlyError::TooLarge { .. })));
        // A list longer than the body is found while reading.
        let mut lists = bin.clone();
        let at = lists.windows(10).position(|w| w == b"end_header").unwrap();
        lists.splice(
            at..at,
            b"element face 1\nproperty list uchar int vertex_indices\n"
                .iter()
                .copied(),
        );
        lists.extend_from_slice(&[3, 0, 0, 0, 0]);
        assert!(matches!(parse_ply(&lists), Err(PlyError::Truncated { .. })));
    }

    #[test]
    fn big_endian_binary_reads_like_little_endian() {
        let pts: [[f64; 3]; 2] = [[1.5, -2.0, 3.25], [0.0, 7.0, -1.0]];
        let mut be = b"ply\nformat binary_big_endian 1.0\ncomment written by hand\nelement vertex 2\nproperty double x\nproperty uchar red\nproperty float y\nproperty short z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n".to_vec();
        for p in &pts {
            be.extend_from_slice(&p[0].to_be_bytes());
            be.push(200);
            be.extend_from_slice(&(p[1] as f32).to_be_bytes());
            be.extend_from_slice(&(p[2].round() as i16).to_be_bytes());
        }
        be.push(2);
        be.extend_from_slice(&1i32.to_be_bytes());
        be.extend_from_slice(&0i32.to_be_bytes());
        let got = parse_ply(&be).unwrap();
        assert_eq!(got, vec![[1.5, -2.0, 3.0], [0.0, 7.0, -1.0]]);
    }

    #[test]
    fn corrupt_files_are_typed_errors() {
        assert!(matches!(parse_ply(b"hello\n"), Err(PlyError::NotPly)));
        assert!(matches!(parse_ply(b""), Err(PlyError::NotPly)));
        assert!(matches!(
            parse_ply(b"ply\nformat binary_middle_endian 1.0\nend_header\n"),
            Err(PlyError::UnsupportedFormat(_))
        ));
        assert!(matches!(
            parse_ply(
                b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n"
            ),
            Err(PlyError::NoVertices)
        ));
        assert!(matches!(
            parse_ply(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 a 3\n"),
            Err(PlyError::BadValue { .. })
        ));
        assert!(matches!(
            parse_ply(b"ply\nformat ascii 1.0\nelement vertex x\n"),
            Err(PlyError::BadHeader { .. })
        ));
    }

    const XYZ: &str = "property float x\nproperty float y\nproperty float z\n";

    fn too_large(data: &[u8]) -> bool {
        matches!(parse_ply(data), Err(PlyError::TooLarge { .. }))
    }

    #[test]
    fn declared_counts_are_bounded_by_the_file() {
        // An element without properties and a count near usize::MAX used to loop forever.
        let pad = format!(
            "ply\nformat binary_little_endian 1.0\nelement vertex 1\n{XYZ}element pad 18446744073709551615\nend_header\n"
        );
        let mut bin = pad.into_bytes();
        bin.extend_from_slice(&[0u8; 12]);
        assert!(too_large(&bin));
        let ascii = format!(
            "ply\nformat ascii 1.0\nelement vertex 1\n{XYZ}element pad 18446744073709551615\nend_header\n1 2 3\n"
        );
        assert!(too_large(ascii.as_bytes()));
        // A vertex count the body cannot hold, binary (12 bytes each) and ascii.
        for n in ["2", "1000000000000", "18446744073709551615"] {
            let mut bin = format!(
                "ply\nformat binary_little_endian 1.0\nelement vertex {n}\n{XYZ}end_header\n"
            )
            .into_bytes();
            bin.extend_from_slice(&[0u8; 12]);
            assert!(too_large(&bin), "{n}");
            let ascii =
                format!("ply\nformat ascii 1.0\nelement vertex {n}\n{XYZ}end_header\n1 2 3\n");
            assert!(too_large(ascii.as_bytes()), "{n}");
        }
        // Overflowing count × size across elements is refused, not wrapped.
        let mut bin = format!(
            "ply\nformat binary_little_endian 1.0\nelement vertex 1\n{XYZ}element face 9223372036854775807\nproperty list uchar int vertex_indices\nend_header\n"
        )
        .into_bytes();
        bin.extend_from_slice(&[0u8; 12]);
        assert!(too_large(&bin));
        // Exactly enough is fine; the tightest ascii body (no trailing newline) too.
        let mut bin =
            format!("ply\nformat binary_little_endian 1.0\nelement vertex 1\n{XYZ}end_header\n")
                .into_bytes();
        bin.extend_from_slice(&[0u8; 12]);
        assert_eq!(parse_ply(&bin).unwrap(), vec![[0.0; 3]]);
        let ascii = format!("ply\nformat ascii 1.0\nelement vertex 1\n{XYZ}end_header\n1 2 3");
        assert_eq!(parse_ply(ascii.as_bytes()).unwrap(), vec![[1.0, 2.0, 3.0]]);
    }
}
