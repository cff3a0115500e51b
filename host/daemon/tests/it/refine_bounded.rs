//! A fine raster triggered by a weak excess on a coarse low-risk line is cut short once it
//! has bounded its source: the journal splices out its remaining lines (a `splice` with
//! `remove` > 1 and nothing inserted), fewer of its sweeps are flown than it planned, and the
//! leak is reported once, from the refinement.

use std::time::Duration;

use crate::common::*;
use apache_hil_sim::scene::{GasVolume, Scene};
use apache_hil_sim::world::{World, WorldConfig};
use nalgebra::Vector3;

/// Paper-lab with a small compact cell (8 cm, 240 ppm·m through its centre, 1° across) just
/// in front of the bare wall above the pipes, a low-risk plane the risk plan crosses with lines
/// 4° apart at 40 °/s: a reading of the line at tilt 15° averages it over a 4° stretch, half a
/// degree off its centre, into a weak excess.
fn scene() -> Scene {
    let mut s = Scene::paper_lab();
    s.gas = vec![GasVolume::Sphere {
        center: Vector3::new(4.38, -0.569, 2.225),
        radius: 0.04,
        ppm: 3_000.0,
    }];
    s
}

fn sweeps(segs: &serde_json::Value) -> usize {
    segs.as_array()
        .map_or(0, |v| v.iter().filter(|s| s["kind"] == "sweep").count())
}

#[tokio::test(start_paused = true)]
async fn a_fine_raster_stops_once_it_has_bounded_its_source() {
    let dir = data_dir("refine-bounded");
    let (h, runner) = sim(World::new(scene(), WorldConfig::default()));
    let test = async {
        let cfg = config(&dir);
        let (d, mut c) = start(h, &cfg).await;
        c.run_job(wall_risk_job(1), 1, Duration::from_secs(900))
            .await;
        d.shutdown().await;
        drop(c);
        let records = journal(&dir, 1);
        let splices: Vec<&serde_json::Value> =
            records.iter().filter(|r| r["t"] == "splice").collect();
        // Each refinement's splice inserts its fine raster (and the rest of the interrupted
        // line); a bounded one is followed by a splice removing what was left of it.
        let refined: Vec<(usize, &serde_json::Value)> = splices
            .iter()
            .enumerate()
            .filter(|(_, s)| s["refined"].as_array().is_some_and(|r| !r.is_empty()))
            .map(|(i, s)| (i, *s))
            .collect();
        assert!(!refined.is_empty(), "no refinement: {}", report(&dir, 1));
        let cuts: Vec<&serde_json::Value> = splices
            .iter()
            .filter(|s| s["remove"].as_u64().unwrap() > 1 && sweeps(&s["insert"]) == 0)
            .copied()
            .collect();
        assert!(
            !cuts.is_empty(),
            "no fine raster was cut short: {splices:?}"
        );
        // A cut flown within one refinement's fine raster (before the next refinement, so
        // the indices are the refinement's own) removes sweeps it planned and never flew.
        let is_cut = |s: &&&serde_json::Value| {
            s["remove"].as_u64().unwrap() > 1 && sweeps(&s["insert"]) == 0
        };
        let (first, cut) = refined
            .iter()
            .enumerate()
            .find_map(|(k, &(i, s))| {
                let next = refined.get(k + 1).map_or(splices.len(), |n| n.0);
                splices[i + 1..next].iter().find(is_cut).map(|c| (s, *c))
            })
            .expect("a refinement cut short");
        let insert = first["insert"].as_array().unwrap();
        let start = first["at"].as_u64().unwrap() as usize;
        let (at, removed) = (
            cut["at"].as_u64().unwrap() as usize,
            cut["remove"].as_u64().unwrap() as usize,
        );
        assert!(
            at >= start && at + removed <= start + insert.len(),
            "{first} / {cut}"
        );
        // The segment at `at` was in flight when the source was bounded; the rest were not
        // flown.
        let planned = sweeps(&first["insert"]);
        let never_flown = insert[at - start + 1..at - start + removed]
            .iter()
            .filter(|s| s["kind"] == "sweep")
            .count();
        println!(
            "refinement: {planned} sweeps planned (the fine raster and the rest of the line), \
             {never_flown} never flown; {} cuts in {} refinements",
            cuts.len(),
            refined.len()
        );
        assert!(never_flown >= 1, "{first} / {cut}");

        // The trigger was a weak excess: below the fixed alarm the older daemon needed.
        let trigger = first["refined"][0]["reading"].as_u64().unwrap();
        let readings =
            std::fs::read_to_string(dir.join("jobs/1/readings.jsonl")).unwrap_or_default();
        let values: Vec<(u64, f64)> = readings
            .lines()
            .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
            .filter_map(|v| Some((v["index"].as_u64()?, v["ppm_m"].as_f64()?)))
            .collect();
        let mut all: Vec<f64> = values.iter().map(|v| v.1).collect();
        all.sort_by(f64::total_cmp);
        let median = all[all.len() / 2];
        let at_trigger = values.iter().find(|v| v.0 == trigger).expect("trigger").1;
        println!("trigger reading {trigger}: {at_trigger:.1} ppm·m, median {median:.1}");
        let alarm = apache_analysis::planning::PlannerConfig::default().alarm_ppm_m;
        assert!(
            at_trigger - median < alarm,
            "the trigger was not weak: {at_trigger} vs median {median}"
        );

        let r = report(&dir, 1);
        let leaks = r["leaks"].as_array().unwrap();
        assert_eq!(leaks.len(), 1, "one source, one leak: {r}");
        assert!(leaks[0]["from_refinement"].as_bool().unwrap(), "{r}");
    };
    // The simulator may end as the daemon shuts down, before the checks after it.
    let run = async {
        runner.run().await;
        std::future::pending::<()>().await
    };
    tokio::select! {
        _ = run => unreachable!(),
        _ = test => {}
    }
    let _ = std::fs::remove_dir_all(&dir);
}
