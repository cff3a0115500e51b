//! Cloud files written by other tools: the fixtures in `tests/fixtures/` were written by
//! Open3D 0.20 (`make_fixtures.py` there) in each PCD encoding and as binary PLY; a
//! hand-written organised PCD carries NaN pixels and doubles.

use std::path::PathBuf;

use apache_analysis::planning::pcd::parse_pcd;
use apache_analysis::planning::{ply, read_points};

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

/// The 24 points `make_fixtures.py` writes.
fn expected() -> Vec<[f64; 3]> {
    (0..24)
        .map(|k| {
            let (row, col) = (k / 6, k % 6);
            [2.0 + 0.01 * k as f64, 0.1 * col as f64, 0.2 * row as f64]
        })
        .collect()
}

fn close(a: &[[f64; 3]], b: &[[f64; 3]], tol: f64) {
    assert_eq!(a.len(), b.len());
    for (p, q) in a.iter().zip(b) {
        for k in 0..3 {
            assert!((p[k] - q[k]).abs() < tol, "{p:?} vs {q:?}");
        }
    }
}

#[test]
fn open3d_pcd_in_every_encoding_and_its_ply() {
    for f in [
        "open3d_ascii.pcd",
        "open3d_binary.pcd",
        "open3d_compressed.pcd",
        "open3d_binary.ply",
    ] {
        let pts = read_points(&fixture(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        close(&pts, &expected(), 1e-6);
    }
    // The same bytes through the in-memory entry point.
    let data = std::fs::read(fixture("open3d_compressed.pcd")).unwrap();
    close(&parse_pcd(&data).unwrap(), &expected(), 1e-6);
    // Every truncation of the compressed file is an error, never a panic or a short cloud.
    for cut in 0..data.len() {
        assert!(parse_pcd(&data[..cut]).is_err(), "cut at {cut}");
    }
}

#[test]
fn organised_binary_pcd_with_nan_pixels_and_doubles() {
    // A 3x2 organised cloud, fields in PCL's organised order with padding, F8 coordinates.
    let mut b = b"# .PCD v0.7\nVERSION 0.7\nFIELDS _ y x rgba z\nSIZE 1 8 8 4 8\nTYPE U F F U F\nCOUNT 4 1 1 1 1\nWIDTH 3\nHEIGHT 2\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 6\nDATA binary\n".to_vec();
    let mut want = Vec::new();
    for k in 0..6 {
        let (x, y, z) = (1.0 + k as f64, -0.5 * k as f64, 0.25);
        let z = if k == 2 || k == 4 { f64::NAN } else { z };
        b.extend_from_slice(&[0; 4]);
        b.extend_from_slice(&y.to_le_bytes());
        b.extend_from_slice(&x.to_le_bytes());
        b.extend_from_slice(&0xff00_00ffu32.to_le_bytes());
        b.extend_from_slice(&z.to_le_bytes());
        if z.is_finite() {
            want.push([x, y, z]);
        }
    }
    assert_eq!(parse_pcd(&b).unwrap(), want);
}

#[test]
fn huge_declared_counts_are_refused_from_the_header() {
    let mut bin = b"ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nelement pad 18446744073709551615\nend_header\n".to_vec();
    bin.extend_from_slice(&[0; 12]);
    assert!(matches!(
        ply::parse_ply(&bin),
        Err(ply::PlyError::TooLarge { .. })
    ));
    let pcd = b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 18446744073709551615\nHEIGHT 1\nPOINTS 18446744073709551615\nDATA binary\n\0\0\0\0\0\0\0\0\0\0\0\0";
    assert!(parse_pcd(pcd).is_err());
}
