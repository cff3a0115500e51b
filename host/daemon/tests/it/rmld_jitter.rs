//! Measurement (ignored by default, real time): the RMLD driver reads at the device's native
//! rate over a real pseudo-terminal. Prints the p99 deviation of the reading interval from the
//! native period; the bar is 5 ms.
//!
//! ```text
//! cargo test -p apache-daemon --release --test it rmld_jitter -- --ignored --nocapture
//! ```

use std::sync::Arc;
use std::time::Duration;

use apache_daemon::devices::line::{LineDevice, LineDeviceConfig};
use apache_daemon::devices::{RmldModel, SerialConnector};
use apache_hil_sim::ports::{self, PtyConfig};
use apache_hil_sim::scene::Scene;
use apache_hil_sim::world::{World, WorldConfig};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "real-time measurement (~30 s); run with --ignored --nocapture"]
async fn rmld_interval_jitter_over_a_pty() {
    // The simulator runs on its own thread (its world is not Send), against the wall clock.
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        let local = tokio::task::LocalSet::new();
        local.block_on(&rt, async move {
            let world = World::new(Scene::paper_lab(), WorldConfig::default());
            let (h, runner) = ports::pty(world, PtyConfig::default()).unwrap();
            tx.send(h.paths.clone()).unwrap();
            let _keep = h;
            runner.run().await;
        });
    });
    let paths = rx.recv().unwrap();
    let rate = 10.0;
    let dev = LineDevice::spawn(
        Arc::new(SerialConnector {
            path: paths.rmld_serial.clone(),
            baud: 115_200,
        }),
        RmldModel,
        LineDeviceConfig::for_rate("rmld", rate, 0.0),
    );
    let mut sub = dev.subscribe();
    // Skip the start-up (port open, first lines).
    for _ in 0..5 {
        tokio::time::timeout(Duration::from_secs(5), sub.recv())
            .await
            .unwrap()
            .unwrap();
    }
    let n = 300;
    let mut stamps = Vec::with_capacity(n);
    while stamps.len() < n {
        let s = tokio::time::timeout(Duration::from_secs(5), sub.recv())
            .await
            .unwrap()
            .unwrap();
        stamps.push(s.arrived);
    }
    let period = 1.0 / rate;
    let mut dev_ms: Vec<f64> = stamps
        .windows(2)
        .map(|w| ((w[1] - w[0]).as_secs_f64() - period).abs() * 1000.0)
        .collect();
    dev_ms.sort_by(f64::total_cmp);
    let p = |q: f64| dev_ms[((dev_ms.len() - 1) as f64 * q).round() as usize];
    let mean_interval = (*stamps.last().unwrap() - stamps[0]).as_secs_f64() / (n - 1) as f64;
    println!(
        "RMLD over pty: {} intervals, mean {:.3} ms (native {:.1} ms); |deviation| p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms",
        dev_ms.len(),
        mean_interval * 1000.0,
        period * 1000.0,
        p(0.5),
        p(0.99),
        dev_ms.last().unwrap()
    );
    assert!(p(0.99) < 5.0, "p99 deviation {:.3} ms", p(0.99));
}
