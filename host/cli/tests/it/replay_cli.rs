//! `apache-head replay`: a demo job's recording rebuilds its report, gas image and readings;
//! a file that is not a recording is refused with a message.

use std::path::Path;
use std::process::Command;

use serde_json::Value;

/// Replays `<out>/<strategy>/recording.mcap` for both demo strategies and checks the
/// rebuilt report equals the live one, and the rebuilt readings.jsonl the live file.
pub fn check_demo_recordings(out: &Path) {
    for strategy in ["raster", "risk"] {
        let dir = out.join(strategy);
        let replayed = out.join(format!("replayed-{strategy}"));
        let o = Command::new(env!("CARGO_BIN_EXE_apache-head"))
            .arg("replay")
            .arg(dir.join("recording.mcap"))
            .arg("--out")
            .arg(&replayed)
            .arg("--json")
            .output()
            .expect("run apache-head replay");
        assert!(
            o.status.success(),
            "replay of the {strategy} recording failed: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let got: Value = serde_json::from_slice(&o.stdout).expect("one JSON report");
        let live: Value =
            serde_json::from_slice(&std::fs::read(dir.join("report.json")).unwrap()).unwrap();
        assert_eq!(got, live, "the replayed {strategy} report differs");
        let from_file: Value =
            serde_json::from_slice(&std::fs::read(replayed.join("report.json")).unwrap()).unwrap();
        assert_eq!(from_file, live);
        assert_eq!(
            std::fs::read_to_string(replayed.join("readings.jsonl")).unwrap(),
            std::fs::read_to_string(dir.join("readings.jsonl")).unwrap(),
            "the replayed {strategy} readings differ"
        );
        assert!(replayed.join("gas.png").exists());
    }
}

#[test]
fn replay_refuses_a_file_that_is_not_a_recording() {
    let dir = crate::scratch("replay_refuses");
    let bogus = dir.join("not.mcap");
    std::fs::write(&bogus, b"{\"this is\": \"json\"}").unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_apache-head"))
        .arg("replay")
        .arg(&bogus)
        .arg("--out")
        .arg(dir.join("out"))
        .output()
        .expect("run apache-head replay");
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("cannot read the recording"), "{err}");
}
