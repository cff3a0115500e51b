//! Bad numbers on the command line: each is refused by its parser with exit code 2 and one
//! line on stderr, before any file is read or any link is opened (the `--tcp` address
//! below has no daemon behind it, so a command that got past parsing would fail to
//! connect, not refuse a number).

use std::process::Command;

fn refused(bin: &str, args: &[&str]) {
    let o = Command::new(bin).args(args).output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{args:?}: {stderr}");
    assert_eq!(stderr.trim_end().lines().count(), 1, "{args:?}: {stderr:?}");
    assert!(stderr.contains("invalid value"), "{args:?}: {stderr}");
    assert!(o.stdout.is_empty(), "{args:?}");
}

#[test]
fn apache_ctl_refuses_bad_numbers_with_exit_code_2() {
    let ctl = env!("CARGO_BIN_EXE_apache-ctl");
    let tcp = ["--tcp", "127.0.0.1:9"];
    for args in [
        &["goto", "nan", "nan"][..],
        &["goto", "inf", "0"],
        &["goto", "0", "-inf"],
        &["goto", "1e12", "0"],
        &["goto", "10", "5", "--speed=-5"],
        &["goto", "10", "5", "--speed", "0"],
        &["goto", "10", "5", "--speed", "nan"],
        &["inspect", "--spacing=-1"],
        &["inspect", "--spacing", "0"],
        &["inspect", "--velocity", "inf"],
        &["inspect", "--depth-resolution", "nan"],
        &["inspect", "--window", "-inf,inf,-10,10"],
        &["inspect", "--head-pose", "nan,0,1,0"],
        &["inspect", "--head-pose", "0,0,1,inf"],
        &["inspect", "--head-pose", "0,1e6,1,0"],
        &["inspect", "--head-pose", "0,0,1"],
        &["confirm", "nan", "0"],
        &["confirm", "-inf", "0"],
        &["confirm", "1", "2", "--radius", "0"],
        &["confirm", "1", "2", "--radius=-3"],
        &["confirm", "1", "2", "--head-pose", "nan,0,1,0"],
        &["confirm", "1", "2", "--head-pose=0,0,1,-361"],
        &["confirm", "1", "2", "--head-pose", "0,0,1"],
    ] {
        let mut full = tcp.to_vec();
        full.extend_from_slice(args);
        refused(ctl, &full);
    }
    let mut full = vec!["--timeout", "nan"];
    full.extend_from_slice(&tcp);
    full.push("status");
    refused(ctl, &full);
}

#[test]
fn apache_head_refuses_bad_numbers_with_exit_code_2() {
    let head = env!("CARGO_BIN_EXE_apache-head");
    let dir = crate::scratch("bad-args");
    let out = dir.join("out");
    let out = out.to_str().unwrap();
    for d in ["-1", "nan", "0", "inf"] {
        refused(
            head,
            &["demo", "--out", out, &format!("--depth-resolution={d}")],
        );
    }
    for args in [
        &["plan", "--cloud", "x.ply", "--step", "0"][..],
        &["plan", "--cloud", "x.ply", "--step", "nan"],
        &["plan", "--cloud", "x.ply", "--window", "nan,1,0,1"],
        &[
            "register",
            "--visual",
            "a.png",
            "--thermal",
            "b.png",
            "--init",
            "1,2,3,0",
        ],
        &[
            "register",
            "--visual",
            "a.png",
            "--thermal",
            "b.png",
            "--init",
            "1,nan,3,1",
        ],
    ] {
        refused(head, args);
    }
    // Nothing was written: the demo never started.
    assert!(!std::path::Path::new(out).exists());
}

#[test]
fn plan_refuses_a_ply_whose_counts_the_file_cannot_hold() {
    let dir = crate::scratch("bad-ply");
    let ply = dir.join("pad.ply");
    let mut bytes = b"ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nelement pad 18446744073709551615\nend_header\n".to_vec();
    bytes.extend_from_slice(&[0u8; 12]);
    std::fs::write(&ply, bytes).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_apache-head"))
        .args(["plan", "--cloud", ply.to_str().unwrap()])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("pad.ply") && stderr.contains("element pad"),
        "{stderr}"
    );
}
