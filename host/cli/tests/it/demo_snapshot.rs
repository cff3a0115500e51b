//! `apache-head demo --json` on paper-lab against a stored snapshot, and the README's results
//! table against the same snapshot, so neither the code's figures nor the README's can drift.
//!
//! The demo runs under tokio's paused clock with a fixed seed, so every figure except
//! `wall_time_s` is deterministic: integers and strings must match exactly, floats to 1e-9
//! relative. The README table holds each figure at the precision this file's [`ROWS`] give.
//!
//! After a change that moves the figures on purpose (planner, simulator, random number
//! generator), regenerate the snapshot and the README table in one go and review the diff:
//!
//! ```sh
//! UPDATE_SNAPSHOTS=1 cargo test -p apache-host --test it demo_snapshot
//! ```

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use serde_json::Value;

/// The stored demo JSON, without `wall_time_s`.
const SNAPSHOT: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/snapshots/demo-paper-lab.json"
);

/// The workspace README, whose results table is checked against the snapshot.
const README: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../README.md");

/// Marks the README's results table: the line before it starts with `BEGIN`, the line after it
/// is `END`.
const BEGIN: &str = "<!-- demo-table";
const END: &str = "<!-- /demo-table -->";

/// Relative tolerance of floats: the run is deterministic, this only absorbs the last bit of
/// JSON's decimal round trip.
const REL_TOL: f64 = 1e-9;

/// Where a table cell's figure comes from in the demo JSON.
#[derive(Debug, Clone, Copy)]
enum Src {
    /// Not applicable to this strategy: the cell is `-`.
    None,
    /// The number at a JSON pointer, with this many decimals.
    Num(&'static str, usize),
    /// The length of the array at a JSON pointer.
    Len(&'static str),
}

/// The README table's rows: label, raster column, risk-based column.
const ROWS: [(&str, Src, Src); 8] = [
    (
        "gas scan, simulated s",
        Src::Num("/raster/scan_time_s", 1),
        Src::Num("/risk/scan_time_s", 1),
    ),
    (
        "depth scan first, simulated s",
        Src::None,
        Src::Num("/risk/depth_scan_time_s", 1),
    ),
    (
        "RMLD readings",
        Src::Num("/raster/samples", 0),
        Src::Num("/risk/samples", 0),
    ),
    (
        "leaks found",
        Src::Len("/raster/leaks"),
        Src::Len("/risk/leaks"),
    ),
    (
        "leak peak, ppm·m above background",
        Src::Num("/raster/leaks/0/peak_ppm_m", 0),
        Src::Num("/risk/leaks/0/peak_ppm_m", 0),
    ),
    (
        "leak position to the cell's centre, m",
        Src::Num("/raster/leaks/0/nearest_gas_m", 3),
        Src::Num("/risk/leaks/0/nearest_gas_m", 3),
    ),
    (
        "gas scan time saved vs. raster, %",
        Src::None,
        Src::Num("/reduction_pct", 1),
    ),
    (
        "saved, counting the depth scan, %",
        Src::None,
        Src::Num("/reduction_incl_depth_pct", 1),
    ),
];

fn updating() -> bool {
    std::env::var_os("UPDATE_SNAPSHOTS").is_some_and(|v| v == "1")
}

/// Runs the demo on paper-lab (seed 1) into a scratch directory; its JSON without
/// `wall_time_s`.
fn run_demo() -> Value {
    let out = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("demo_snapshot");
    let _ = std::fs::remove_dir_all(&out);
    let t0 = Instant::now();
    let o = Command::new(env!("CARGO_BIN_EXE_apache-head"))
        .args([
            "demo",
            "--json",
            "--scene",
            "paper-lab",
            "--seed",
            "1",
            "--out",
        ])
        .arg(&out)
        .env_remove("RUST_LOG")
        .output()
        .expect("run apache-head demo");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        o.status.success(),
        "apache-head demo failed ({}):\n{}",
        o.status,
        tail(&stderr, 40)
    );
    eprintln!("apache-head demo: {:.1} s wall", t0.elapsed().as_secs_f64());
    let mut v: Value = serde_json::from_slice(&o.stdout).unwrap_or_else(|e| {
        panic!(
            "stdout is not one JSON object ({e}):\n{}",
            String::from_utf8_lossy(&o.stdout)
        )
    });
    let obj = v.as_object_mut().expect("the demo JSON is an object");
    assert!(
        obj.remove("wall_time_s").is_some_and(|w| w.is_number()),
        "wall_time_s missing"
    );
    // Each strategy's recording replays to its report (recording leaves the figures alone).
    crate::replay_cli::check_demo_recordings(&out);
    let _ = std::fs::remove_dir_all(&out);
    v
}

fn tail(text: &str, lines: usize) -> String {
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

fn read_snapshot() -> Value {
    let text = std::fs::read_to_string(SNAPSHOT).unwrap_or_else(|e| {
        panic!("cannot read {SNAPSHOT} ({e}); create it with UPDATE_SNAPSHOTS=1")
    });
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{SNAPSHOT} is not JSON: {e}"))
}

/// Whether two JSON numbers agree: integers exactly, anything else to [`REL_TOL`].
fn same_number(a: &serde_json::Number, b: &serde_json::Number) -> bool {
    let int = |n: &serde_json::Number| n.as_i64().map(i128::from).or(n.as_u64().map(i128::from));
    match (int(a), int(b)) {
        (Some(x), Some(y)) => x == y,
        _ => match (a.as_f64(), b.as_f64()) {
            (Some(x), Some(y)) => (x - y).abs() <= REL_TOL * x.abs().max(y.abs()),
            _ => false,
        },
    }
}

/// Every difference between `got` and `want`, one line each, named by JSON pointer.
fn diff(path: &str, got: &Value, want: &Value, out: &mut Vec<String>) {
    match (got, want) {
        (Value::Object(g), Value::Object(w)) => {
            for (k, wv) in w {
                let p = format!("{path}/{k}");
                match g.get(k) {
                    Some(gv) => diff(&p, gv, wv, out),
                    None => out.push(format!("{p}: missing (snapshot {wv})")),
                }
            }
            for (k, gv) in g {
                if !w.contains_key(k) {
                    out.push(format!("{path}/{k}: new key {gv} (not in the snapshot)"));
                }
            }
        }
        (Value::Array(g), Value::Array(w)) => {
            if g.len() != w.len() {
                out.push(format!(
                    "{path}: {} elements, snapshot {}",
                    g.len(),
                    w.len()
                ));
            }
            for (i, (gv, wv)) in g.iter().zip(w).enumerate() {
                diff(&format!("{path}/{i}"), gv, wv, out);
            }
        }
        (Value::Number(g), Value::Number(w)) => {
            if !same_number(g, w) {
                out.push(format!("{path}: got {g}, snapshot {w}"));
            }
        }
        _ => {
            if got != want {
                out.push(format!("{path}: got {got}, snapshot {want}"));
            }
        }
    }
}

/// The text of one table cell from the snapshot.
fn cell(snapshot: &Value, src: Src) -> String {
    match src {
        Src::None => "-".to_owned(),
        Src::Num(ptr, decimals) => match snapshot.pointer(ptr).and_then(Value::as_f64) {
            Some(x) => format!("{x:.decimals$}"),
            None => "-".to_owned(),
        },
        Src::Len(ptr) => snapshot
            .pointer(ptr)
            .and_then(Value::as_array)
            .map_or("-".to_owned(), |a| a.len().to_string()),
    }
}

/// The README's table: the line range of its rows (header, separator, data) and the rows'
/// cells.
fn readme_table(readme: &str) -> (std::ops::Range<usize>, Vec<Vec<String>>) {
    let lines: Vec<&str> = readme.lines().collect();
    let begin = lines
        .iter()
        .position(|l| l.starts_with(BEGIN))
        .unwrap_or_else(|| panic!("README.md has no line starting with {BEGIN:?}"));
    let end = lines[begin..]
        .iter()
        .position(|l| l.trim() == END)
        .map(|i| begin + i)
        .unwrap_or_else(|| panic!("README.md has no {END:?} after the table"));
    let rows: Vec<Vec<String>> = lines[begin + 1..end]
        .iter()
        .map(|l| {
            let l = l.trim();
            assert!(
                l.starts_with('|') && l.ends_with('|'),
                "not a table row: {l:?}"
            );
            l[1..l.len() - 1]
                .split('|')
                .map(|c| c.trim().to_owned())
                .collect()
        })
        .collect();
    assert!(rows.len() >= 2, "the README table has no header");
    (begin + 1..end, rows)
}

/// The table's data rows as they must read for `snapshot`.
fn expected_rows(snapshot: &Value) -> Vec<[String; 3]> {
    ROWS.iter()
        .map(|&(label, raster, risk)| {
            [
                label.to_owned(),
                cell(snapshot, raster),
                cell(snapshot, risk),
            ]
        })
        .collect()
}

/// Every cell of the README table that differs from the snapshot, one line each.
fn table_diff(rows: &[Vec<String>], snapshot: &Value) -> Vec<String> {
    let data = &rows[2..];
    let mut out = Vec::new();
    for r in data {
        if r.len() != 3 || !ROWS.iter().any(|(label, _, _)| *label == r[0]) {
            out.push(format!(
                "README row {r:?}: not a row this test knows (labels: {:?})",
                ROWS.map(|r| r.0)
            ));
        }
    }
    for want in expected_rows(snapshot) {
        let Some(got) = data.iter().find(|r| r.first() == Some(&want[0])) else {
            out.push(format!("README row {:?}: missing", want[0]));
            continue;
        };
        for (col, name) in [(1, "raster"), (2, "risk-based")] {
            let g = got.get(col).map_or("", String::as_str);
            if g != want[col] {
                out.push(format!(
                    "README {:?}, {name}: {g:?}, snapshot {:?}",
                    want[0], want[col]
                ));
            }
        }
    }
    out
}

/// Rewrites the README table's data rows from `snapshot`, keeping its header.
fn update_readme(snapshot: &Value) {
    let readme = std::fs::read_to_string(README).expect("read README.md");
    let (range, _) = readme_table(&readme);
    let lines: Vec<&str> = readme.lines().collect();
    let mut new: Vec<String> = lines[..range.start + 2]
        .iter()
        .map(|l| l.to_string())
        .collect();
    for [label, raster, risk] in expected_rows(snapshot) {
        new.push(format!("| {label} | {raster} | {risk} |"));
    }
    new.extend(lines[range.end..].iter().map(|l| l.to_string()));
    let mut text = new.join("\n");
    if readme.ends_with('\n') {
        text.push('\n');
    }
    std::fs::write(README, text).expect("write README.md");
}

fn write_snapshot(v: &Value) {
    let path = Path::new(SNAPSHOT);
    std::fs::create_dir_all(path.parent().expect("a parent")).expect("create snapshots/");
    let text = serde_json::to_string_pretty(v).expect("serialise") + "\n";
    std::fs::write(path, text).expect("write the snapshot");
}

#[test]
fn demo_json_matches_the_snapshot() {
    let got = run_demo();
    if updating() {
        write_snapshot(&got);
        update_readme(&got);
        eprintln!("UPDATE_SNAPSHOTS=1: rewrote {SNAPSHOT} and the README table");
        return;
    }
    let want = read_snapshot();
    let mut diffs = Vec::new();
    diff("", &got, &want, &mut diffs);
    assert!(
        diffs.is_empty(),
        "apache-head demo --json differs from {SNAPSHOT} in {} place(s):\n  {}\n\
         If the change is intended, regenerate the snapshot and the README table with\n  \
         UPDATE_SNAPSHOTS=1 cargo test -p apache-host --test it demo_snapshot",
        diffs.len(),
        diffs.join("\n  ")
    );
}

#[test]
fn readme_table_matches_the_snapshot() {
    if updating() {
        // `demo_json_matches_the_snapshot` rewrites the table from the fresh run.
        return;
    }
    let readme = std::fs::read_to_string(README).expect("read README.md");
    let (_, rows) = readme_table(&readme);
    let diffs = table_diff(&rows, &read_snapshot());
    assert!(
        diffs.is_empty(),
        "the README's results table differs from {SNAPSHOT}:\n  {}\n\
         Regenerate both with UPDATE_SNAPSHOTS=1 cargo test -p apache-host --test it demo_snapshot",
        diffs.join("\n  ")
    );
}

#[test]
fn the_comparison_reports_every_kind_of_difference() {
    let want: Value = serde_json::json!({
        "n": 1, "x": 100.0, "s": "a", "gone": true, "list": [1, 2], "obj": {"y": 0.5}
    });
    let got: Value = serde_json::json!({
        "n": 2, "x": 100.0 + 1e-6, "s": "b", "new": null, "list": [1], "obj": {"y": 0.5}
    });
    let mut d = Vec::new();
    diff("", &got, &want, &mut d);
    let joined = d.join("\n");
    for needle in [
        "/n: got 2",
        "/x: got",
        "/s: got",
        "/gone: missing",
        "/new: new key",
        "/list: 1 elements",
    ] {
        assert!(joined.contains(needle), "{needle} not in\n{joined}");
    }
    assert_eq!(d.len(), 6, "{joined}");
    // Within the tolerance, and an integral float against an integral float.
    let mut none = Vec::new();
    diff(
        "",
        &serde_json::json!({"x": 100.0 + 1e-12, "y": 6.0}),
        &serde_json::json!({"x": 100.0, "y": 6.0}),
        &mut none,
    );
    assert!(none.is_empty(), "{none:?}");

    let snap: Value = serde_json::json!({
        "raster": {"scan_time_s": 269.24, "samples": 2444, "leaks": []},
        "risk": {"scan_time_s": 111.16, "depth_scan_time_s": 104.0, "samples": 940,
                 "leaks": [{"peak_ppm_m": 827.6, "nearest_gas_m": 0.0466}]},
        "reduction_pct": 58.71, "reduction_incl_depth_pct": 20.08
    });
    let mut rows: Vec<Vec<String>> = vec![vec![], vec![]];
    rows.extend(expected_rows(&snap).into_iter().map(Vec::from));
    assert!(table_diff(&rows, &snap).is_empty());
    assert_eq!(rows[2][1], "269.2");
    assert_eq!(rows[5][1], "0");
    assert_eq!(rows[6][1], "-");
    assert_eq!(rows[6][2], "828");
    assert_eq!(rows[7][2], "0.047");
    rows[2][2] = "111.3".to_owned();
    rows.pop();
    let d = table_diff(&rows, &snap);
    assert_eq!(d.len(), 2, "{d:?}");
}
