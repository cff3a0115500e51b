//! PCD point clouds (PCL's format, as Open3D and PCL write them): `DATA ascii`, `binary` and
//! `binary_compressed` (LZF), fields `x y z` plus any others in any order, types `F` (4 or
//! 8 bytes), `I` and `U` (1, 2, 4 or 8 bytes), organised (`HEIGHT` > 1) or not. Points with a
//! non-finite coordinate (PCL's marker of an invalid pixel) are dropped.
//!
//! The reader never panics and bounds its work by the file: the declared point count must fit
//! the body (binary: the point size per point; ascii: two bytes per value; compressed: the
//! uncompressed size must equal count × point size and LZF cannot expand more than about 88
//! times, so the compressed bytes bound what is allocated).

use std::path::Path;

/// Errors reading a PCD file.
#[derive(Debug, thiserror::Error)]
pub enum PcdError {
    /// The file could not be read.
    #[error("i/o error: {0}")]
    Io(#[from] std::io::Error),
    /// A header line could not be understood.
    #[error("bad PCD header line {line}: {message}")]
    BadHeader {
        /// 1-based header line.
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// The header lacks `x`, `y` or `z`, or a required line.
    #[error("PCD header incomplete: {0}")]
    Incomplete(String),
    /// The `DATA` encoding is not ascii, binary or binary_compressed.
    #[error("unsupported PCD data encoding {0}")]
    UnsupportedData(String),
    /// The declared point count cannot fit in the file.
    #[error("PCD declares {points} points: {message}")]
    TooLarge {
        /// The declared count.
        points: usize,
        /// Why it cannot be.
        message: String,
    },
    /// The body ended early or is malformed.
    #[error("PCD body: {0}")]
    BadBody(String),
}

/// Reads the finite `x y z` points of a PCD file.
pub fn read_pcd(path: &Path) -> Result<Vec<[f64; 3]>, PcdError> {
    parse_pcd(&std::fs::read(path)?)
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    F,
    I,
    U,
}

#[derive(Debug, Clone)]
struct Field {
    name: String,
    size: usize,
    kind: Kind,
    count: usize,
}

impl Field {
    /// The value of the first element at `b` (`b.len() >= size`), little-endian as PCL writes.
    fn read(&self, b: &[u8]) -> f64 {
        let mut a = [0u8; 8];
        a[..self.size].copy_from_slice(&b[..self.size]);
        match (self.kind, self.size) {
            (Kind::F, 4) => f64::from(f32::from_le_bytes([a[0], a[1], a[2], a[3]])),
            (Kind::F, _) => f64::from_le_bytes(a),
            (Kind::U, 1) => f64::from(a[0]),
            (Kind::U, 2) => f64::from(u16::from_le_bytes([a[0], a[1]])),
            (Kind::U, 4) => f64::from(u32::from_le_bytes([a[0], a[1], a[2], a[3]])),
            (Kind::U, _) => u64::from_le_bytes(a) as f64,
            (Kind::I, 1) => f64::from(a[0] as i8),
            (Kind::I, 2) => f64::from(i16::from_le_bytes([a[0], a[1]])),
            (Kind::I, 4) => f64::from(i32::from_le_bytes([a[0], a[1], a[2], a[3]])),
            (Kind::I, _) => i64::from_le_bytes(a) as f64,
        }
    }
}

/// Largest header accepted, lines (a PCD header has about ten).
const MAX_HEADER_LINES: usize = 256;

/// Most output bytes one LZF input byte can produce (a 3-byte back-reference copies 264).
const LZF_MAX_RATIO: usize = 88;

/// Parses PCD bytes into the finite `x y z` points.
pub fn parse_pcd(data: &[u8]) -> Result<Vec<[f64; 3]>, PcdError> {
    let mut pos = 0;
    let mut fields: Vec<Field> = Vec::new();
    let (mut sizes, mut types, mut counts): (Vec<usize>, Vec<Kind>, Option<Vec<usize>>) =
        (Vec::new(), Vec::new(), None);
    let (mut width, mut height, mut points): (Option<usize>, Option<usize>, Option<usize>) =
        (None, None, None);
    let mut encoding = None;
    let mut line_no = 0;
    while encoding.is_none() {
        line_no += 1;
        if line_no > MAX_HEADER_LINES {
            return Err(PcdError::BadHeader {
                line: line_no,
                message: "header too long".into(),
            });
        }
        let rest = data.get(pos..).unwrap_or_default();
        let Some(nl) = rest.iter().position(|&b| b == b'\n') else {
            return Err(PcdError::Incomplete("no DATA line".into()));
        };
        let line = String::from_utf8_lossy(&rest[..nl]).trim().to_string();
        pos += nl + 1;
        let bad = |m: &str| PcdError::BadHeader {
            line: line_no,
            message: format!("{m}: {line:?}"),
        };
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut tok = line.split_whitespace();
        let key = tok.next().unwrap_or_default().to_ascii_uppercase();
        let vals: Vec<&str> = tok.collect();
        let num = |s: &&str| s.parse::<usize>().map_err(|_| bad("not a count"));
        match key.as_str() {
            "VERSION" | "VIEWPOINT" => {}
            "FIELDS" | "COLUMNS" => {
                fields = vals
                    .iter()
                    .map(|n| Field {
                        name: n.to_string(),
                        size: 4,
                        kind: Kind::F,
                        count: 1,
                    })
                    .collect();
            }
            "SIZE" => sizes = vals.iter().map(num).collect::<Result<_, _>>()?,
            "TYPE" => {
                types = vals
                    .iter()
                    .map(|t| match t.to_ascii_uppercase().as_str() {
                        "F" => Ok(Kind::F),
                        "I" => Ok(Kind::I),
                        "U" => Ok(Kind::U),
                        _ => Err(bad("unknown type")),
                    })
                    .collect::<Result<_, _>>()?;
            }
            "COUNT" => counts = Some(vals.iter().map(num).collect::<Result<_, _>>()?),
            "WIDTH" => width = Some(vals.first().map(num).ok_or_else(|| bad("no value"))??),
            "HEIGHT" => height = Some(vals.first().map(num).ok_or_else(|| bad("no value"))??),
            "POINTS" => points = Some(vals.first().map(num).ok_or_else(|| bad("no value"))??),
            "DATA" => {
                encoding = Some(
                    vals.first()
                        .ok_or_else(|| bad("no encoding"))?
                        .to_ascii_lowercase(),
                )
            }
            _ => return Err(bad("unknown key")),
        }
    }
    let n_fields = fields.len();
    if n_fields == 0 || sizes.len() != n_fields || types.len() != n_fields {
        return Err(PcdError::Incomplete(format!(
            "{n_fields} fields but {} sizes and {} types",
            sizes.len(),
            types.len()
        )));
    }
    let counts = counts.unwrap_or_else(|| vec![1; n_fields]);
    if counts.len() != n_fields {
        return Err(PcdError::Incomplete(format!(
            "{n_fields} fields but {} counts",
            counts.len()
        )));
    }
    for (i, f) in fields.iter_mut().enumerate() {
        f.size = sizes[i];
        f.kind = types[i];
        f.count = counts[i];
        let ok = match f.kind {
            Kind::F => matches!(f.size, 4 | 8),
            Kind::I | Kind::U => matches!(f.size, 1 | 2 | 4 | 8),
        };
        if !ok || f.count == 0 || f.count > 1 << 16 {
            return Err(PcdError::Incomplete(format!(
                "field {} has type {:?}, size {} and count {}",
                f.name, f.kind, f.size, f.count
            )));
        }
    }
    let xyz: Vec<usize> = ["x", "y", "z"]
        .iter()
        .map(|n| fields.iter().position(|f| f.name == *n))
        .collect::<Option<_>>()
        .ok_or_else(|| PcdError::Incomplete("no x, y and z fields".into()))?;
    let organised = match (width, height) {
        (Some(w), Some(h)) => w.checked_mul(h),
        (Some(w), None) => Some(w),
        _ => None,
    };
    let n = points
        .or(organised)
        .ok_or_else(|| PcdError::Incomplete("no POINTS".into()))?;
    let body = data.get(pos..).unwrap_or_default();
    let too_large = |message: String| PcdError::TooLarge { points: n, message };
    // Byte offset of each field within a point, and the point size.
    let mut offsets = Vec::with_capacity(n_fields);
    let mut point_size = 0usize;
    for f in &fields {
        offsets.push(point_size);
        point_size += f.size * f.count;
    }
    let encoding = encoding.unwrap_or_default();
    let mut out = Vec::new();
    let mut push = |p: [f64; 3]| {
        if p.iter().all(|v| v.is_finite()) {
            out.push(p);
        }
    };
    match encoding.as_str() {
        "ascii" => {
            let values: usize = fields.iter().map(|f| f.count).sum();
            let need = n
                .checked_mul(values)
                .and_then(|v| v.checked_mul(2))
                .ok_or_else(|| too_large("more than any file can hold".into()))?;
            if need > body.len() + 1 {
                return Err(too_large(format!(
                    "an ascii body of {} bytes holds fewer values",
                    body.len()
                )));
            }
            // Value index of x, y and z within a point's line.
            let starts: Vec<usize> = fields
                .iter()
                .scan(0, |acc, f| {
                    let s = *acc;
                    *acc += f.count;
                    Some(s)
                })
                .collect();
            let want = [starts[xyz[0]], starts[xyz[1]], starts[xyz[2]]];
            let text = String::from_utf8_lossy(body);
            let mut toks = text.split_whitespace();
            for i in 0..n {
                let mut p = [0.0; 3];
                for k in 0..values {
                    let t = toks
                        .next()
                        .ok_or_else(|| PcdError::BadBody(format!("ends at point {i}")))?;
                    if let Some(c) = want.iter().position(|&w| w == k) {
                        p[c] = t.parse::<f64>().map_err(|_| {
                            PcdError::BadBody(format!("bad value {t:?} at point {i}"))
                        })?;
                    }
                }
                push(p);
            }
        }
        "binary" => {
            let need = n
                .checked_mul(point_size)
                .ok_or_else(|| too_large("more than any file can hold".into()))?;
            if need > body.len() {
                return Err(too_large(format!(
                    "needs {need} bytes but the body has {}",
                    body.len()
                )));
            }
            for rec in body[..need].chunks_exact(point_size.max(1)).take(n) {
                let p = [0, 1, 2].map(|c| {
                    let f = &fields[xyz[c]];
                    f.read(&rec[offsets[xyz[c]]..])
                });
                push(p);
            }
        }
        "binary_compressed" => {
            let word = |k: usize| -> Result<usize, PcdError> {
                let b = body
                    .get(k..k + 4)
                    .ok_or_else(|| PcdError::BadBody("no compressed sizes".into()))?;
                Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
            };
            let (csize, usize_) = (word(0)?, word(4)?);
            let need = n
                .checked_mul(point_size)
                .ok_or_else(|| too_large("more than any file can hold".into()))?;
            if usize_ != need {
                return Err(too_large(format!(
                    "the uncompressed size is {usize_} bytes, not {need}"
                )));
            }
            let comp = body.get(8..8 + csize).ok_or_else(|| {
                PcdError::BadBody(format!("compressed data of {csize} bytes truncated"))
            })?;
            if need > csize.saturating_mul(LZF_MAX_RATIO) {
                return Err(too_large(format!(
                    "{csize} compressed bytes cannot expand to {need}"
                )));
            }
            let raw = lzf_decompress(comp, need)?;
            // Structure of arrays: every field's values for all points, field after field.
            let base: Vec<usize> = offsets.iter().map(|&o| o * n).collect();
            for i in 0..n {
                let p = [0, 1, 2].map(|c| {
                    let k = xyz[c];
                    let f = &fields[k];
                    let at = base[k] + i * f.size * f.count;
                    f.read(&raw[at..at + f.size])
                });
                push(p);
            }
        }
        other => return Err(PcdError::UnsupportedData(other.to_string())),
    }
    Ok(out)
}

/// LZF (liblzf, as PCL uses it) into exactly `expected` bytes.
fn lzf_decompress(input: &[u8], expected: usize) -> Result<Vec<u8>, PcdError> {
    let bad = |m: &str| PcdError::BadBody(format!("LZF: {m}"));
    let mut out: Vec<u8> = Vec::with_capacity(expected);
    let mut ip = 0;
    while ip < input.len() {
        let ctrl = usize::from(input[ip]);
        ip += 1;
        if ctrl < 32 {
            let len = ctrl + 1;
            let lit = input
                .get(ip..ip + len)
                .ok_or_else(|| bad("literal run truncated"))?;
            if out.len() + len > expected {
                return Err(bad("output longer than declared"));
            }
            out.extend_from_slice(lit);
            ip += len;
        } else {
            let mut len = ctrl >> 5;
            if len == 7 {
                len += usize::from(*input.get(ip).ok_or_else(|| bad("length truncated"))?);
                ip += 1;
            }
            let lo = usize::from(*input.get(ip).ok_or_else(|| bad("offset truncated"))?);
            ip += 1;
            let back = ((ctrl & 0x1f) << 8) + lo + 1;
            let len = len + 2;
            if back > out.len() {
                return Err(bad("back-reference before the start"));
            }
            if out.len() + len > expected {
                return Err(bad("output longer than declared"));
            }
            let from = out.len() - back;
            // Byte by byte: the reference may overlap what it produces.
            for k in 0..len {
                let b = out[from + k];
                out.push(b);
            }
        }
    }
    if out.len() != expected {
        return Err(bad("output shorter than declared"));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEAD: &str = "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n";

    #[test]
    fn lzf_literals_and_overlapping_references() {
        // "abcabcabcX": 3 literals, a back-reference of 6 at distance 3, 1 literal.
        let comp = [2, b'a', b'b', b'c', (4 << 5), 2, 0, b'X'];
        assert_eq!(lzf_decompress(&comp, 10).unwrap(), b"abcabcabcX");
        assert!(lzf_decompress(&comp, 9).is_err());
        assert!(lzf_decompress(&comp, 11).is_err());
        assert!(
            lzf_decompress(&[(1 << 5), 5], 3).is_err(),
            "reference before start"
        );
    }

    #[test]
    fn ascii_any_field_order_and_nan_dropped() {
        let text = format!(
            "{HEAD}FIELDS rgb z normal x y\nSIZE 4 4 4 8 4\nTYPE U F F F F\nCOUNT 1 1 3 1 1\nWIDTH 3\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 3\nDATA ascii\n7 3 0 0 1 1 2\n7 nan 0 0 1 4 5\n7 6 0 0 1 4 5\n"
        );
        assert_eq!(
            parse_pcd(text.as_bytes()).unwrap(),
            vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]
        );
    }

    #[test]
    fn huge_counts_are_refused_before_work() {
        for enc in ["ascii", "binary", "binary_compressed"] {
            let text = format!(
                "{HEAD}FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 18446744073709551615\nHEIGHT 1\nPOINTS 18446744073709551615\nDATA {enc}\n\0\0\0\0\0\0\0\0\0\0\0\0"
            );
            assert!(
                matches!(
                    parse_pcd(text.as_bytes()),
                    Err(PcdError::TooLarge { .. }) | Err(PcdError::BadBody(_))
                ),
                "{enc}"
            );
        }
        // A compressed body that claims a huge (but consistent) uncompressed size.
        let mut b = format!(
            "{HEAD}FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 100000000\nDATA binary_compressed\n"
        )
        .into_bytes();
        b.extend_from_slice(&4u32.to_le_bytes());
        b.extend_from_slice(&1_200_000_000u32.to_le_bytes());
        b.extend_from_slice(&[0, 0, 0, 0]);
        assert!(matches!(parse_pcd(&b), Err(PcdError::TooLarge { .. })));
        assert!(matches!(
            parse_pcd(b"VERSION 0.7\n"),
            Err(PcdError::Incomplete(_))
        ));
        assert!(matches!(
            parse_pcd(b"FIELDS x y\nSIZE 4 4\nTYPE F F\nPOINTS 0\nDATA ascii\n"),
            Err(PcdError::Incomplete(_))
        ));
        assert!(matches!(
            parse_pcd(b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 0\nDATA zip\n"),
            Err(PcdError::UnsupportedData(_))
        ));
    }
}
