//! `apache-head run`: the daemon against real (or simulated) serial devices.
//!
//! Every configuration key can be overridden: the named flags below for the ports and the
//! data dir, and `--set key.path=value` for anything else (e.g.
//! `--set planner.high.spacing_deg=0.5`, `--set 'keep_out=[{pan_deg=[-5,5],tilt_deg=[0,10]}]'`).
//!
//! Besides the planner link, the daemon always serves `<data_dir>/control.sock` (a Unix
//! socket, mode 0600) with the same requests: `apache-ctl --socket` reaches it while another
//! client holds the (exclusive) serial link. The line printed at start-up names it.

use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{bail, Context};
use apache_daemon::config::apply_override;
use apache_daemon::devices::can::SocketCanOpener;
use apache_daemon::devices::{Connector, Devices, SerialConnector};
use apache_daemon::{Daemon, DaemonConfig};

/// Arguments of `apache-head run`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Configuration file (TOML); defaults for every missing key.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// PTU serial port.
    #[arg(long, value_name = "PATH", conflicts_with = "ptu_can")]
    pub ptu_serial: Option<String>,
    /// PTU CAN interface (SocketCAN, e.g. can0).
    #[arg(long, value_name = "IFACE")]
    pub ptu_can: Option<String>,
    /// RMLD serial port.
    #[arg(long, value_name = "PATH")]
    pub rmld_serial: Option<String>,
    /// LRF serial port.
    #[arg(long, value_name = "PATH")]
    pub lrf_serial: Option<String>,
    /// Planner serial port, or `pty` to create a pseudo-terminal and print its path.
    #[arg(long, value_name = "PATH|pty")]
    pub planner_serial: Option<String>,
    /// Also serve the planner link on this loopback TCP address (development).
    #[arg(long, value_name = "127.0.0.1:PORT")]
    pub planner_tcp: Option<String>,
    /// Data directory (journals, reports).
    #[arg(long, value_name = "DIR")]
    pub data_dir: Option<PathBuf>,
    /// Baud rate of every serial port (overrides the per-port settings).
    #[arg(long)]
    pub baud: Option<u32>,
    /// Serve the live Foxglove view here (WebSocket, e.g. 127.0.0.1:8765; sets
    /// `recording.foxglove`): open it in Foxglove with "Open connection".
    #[arg(long, value_name = "HOST:PORT")]
    pub foxglove: Option<String>,
    /// Override any configuration key: `key.path=value` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

fn load(args: &Args) -> anyhow::Result<DaemonConfig> {
    let mut doc: toml::Table = match &args.config {
        Some(p) => {
            let s =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            // Parse once as a config so unknown keys are reported with file and line.
            DaemonConfig::from_toml_str(&s, &p.display().to_string())?;
            toml::from_str(&s)?
        }
        None => toml::from_str(&DaemonConfig::default().to_toml())?,
    };
    let mut sets: Vec<String> = args.set.clone();
    let mut port = |k: &str, v: &Option<String>| {
        if let Some(v) = v {
            sets.push(format!("{k}={}", toml::Value::String(v.clone())));
        }
    };
    port("ports.ptu_serial", &args.ptu_serial);
    port("ports.ptu_can", &args.ptu_can);
    port("ports.rmld_serial", &args.rmld_serial);
    port("ports.lrf_serial", &args.lrf_serial);
    port("ports.planner_serial", &args.planner_serial);
    port("ports.planner_tcp", &args.planner_tcp);
    port("recording.foxglove", &args.foxglove);
    port(
        "data_dir",
        &args.data_dir.as_ref().map(|d| d.display().to_string()),
    );
    if let Some(b) = args.baud {
        for k in ["ptu_baud", "rmld_baud", "lrf_baud", "planner_baud"] {
            sets.push(format!("ports.{k}={b}"));
        }
    }
    for s in &sets {
        apply_override(&mut doc, s)?;
    }
    let text = toml::to_string(&doc)?;
    Ok(DaemonConfig::from_toml_str(&text, "command line")?)
}

/// Runs `apache-head run`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = load(&args)?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the tokio runtime")?;
    rt.block_on(serve(cfg))
}

fn serial(path: &Option<String>, baud: u32, what: &str) -> anyhow::Result<Arc<dyn Connector>> {
    let Some(p) = path else {
        bail!("no {what} port: pass --{what}-serial PATH (or set ports.{what}_serial)");
    };
    Ok(Arc::new(SerialConnector {
        path: p.clone(),
        baud,
    }))
}

async fn serve(cfg: DaemonConfig) -> anyhow::Result<()> {
    let p = &cfg.ports;
    let lrf = serial(&p.lrf_serial, p.lrf_baud, "lrf")?;
    let rmld = serial(&p.rmld_serial, p.rmld_baud, "rmld")?;
    let settings = cfg.driver_settings();
    let devices = match (&p.ptu_serial, &p.ptu_can) {
        (Some(_), Some(_)) => bail!("give either a PTU serial port or a CAN interface, not both"),
        (None, Some(iface)) => Devices::with_can_ptu(
            SocketCanOpener {
                iface: iface.clone(),
                node: p.ptu_can_node,
            },
            lrf,
            rmld,
            &settings,
        ),
        (ptu, None) => {
            Devices::from_connectors(serial(ptu, p.ptu_baud, "ptu")?, lrf, rmld, &settings)
        }
    };
    // The depth camera is optional: without its port the risk jobs use the LRF.
    let devices = match &p.depthcam_serial {
        Some(path) => devices.with_depth_camera(cfg.depth_camera(Arc::new(SerialConnector {
            path: path.clone(),
            baud: p.depthcam_baud,
        }))),
        None => devices,
    };
    let planner_serial = p.planner_serial.clone();
    let planner_baud = p.planner_baud;
    let planner_tcp = p.planner_tcp.clone();
    let data_dir = cfg.data_dir.clone();
    let foxglove_host = cfg.recording.foxglove.clone();
    let daemon = Daemon::start(cfg, devices).await?;

    // The planner link: a pty we create, or a serial port we open.
    let mut keep_open = Vec::new();
    let shown = match planner_serial.as_deref() {
        Some("pty") => {
            let (master, slave) =
                tokio_serial::SerialStream::pair().context("creating the planner pty")?;
            let path = {
                use tokio_serial::SerialPort;
                slave.name().context("the planner pty has no path")?
            };
            // The slave end stays open so the master never sees a hang-up between planners.
            keep_open.push(slave);
            daemon.serve_planner(master);
            Some(path)
        }
        Some(path) => {
            use tokio_serial::SerialPortBuilderExt;
            let port = tokio_serial::new(path, planner_baud)
                .open_native_async()
                .with_context(|| format!("opening the planner port {path}"))?;
            daemon.serve_planner(port);
            Some(path.to_string())
        }
        None => None,
    };
    if shown.is_none() && planner_tcp.is_none() {
        bail!("no planner link: pass --planner-serial PATH|pty or --planner-tcp ADDR");
    }
    let daemon = Arc::new(daemon);
    let mut accepts = Vec::new();
    let sock = data_dir.join(CONTROL_SOCKET);
    accepts.push(control_socket(&sock, daemon.clone())?);
    if let Some(addr) = &planner_tcp {
        let listener = tokio::net::TcpListener::bind(addr)
            .await
            .with_context(|| format!("binding {addr}"))?;
        if !listener.local_addr()?.ip().is_loopback() {
            bail!("--planner-tcp must be a loopback address (development only)");
        }
        let d = daemon.clone();
        accepts.push(tokio::spawn(async move {
            while let Ok((s, peer)) = listener.accept().await {
                tracing::info!(%peer, "planner connected over TCP");
                d.serve_planner(s);
            }
        }));
    }
    // The port the server got (the configuration may ask for port 0).
    let live = daemon
        .foxglove_port()
        .zip(foxglove_host.and_then(|h| h.parse::<std::net::SocketAddr>().ok()))
        .map(|(port, a)| format!("ws://{}", std::net::SocketAddr::new(a.ip(), port)));
    announce(
        shown.as_deref(),
        planner_tcp.as_deref(),
        live.as_deref(),
        &sock,
    )?;
    wait_for_signal().await;
    for a in &accepts {
        a.abort();
    }
    for a in accepts {
        let _ = a.await;
    }
    let _ = std::fs::remove_file(&sock);
    if let Ok(d) = Arc::try_unwrap(daemon) {
        d.shutdown().await;
    }
    drop(keep_open);
    Ok(())
}

/// The control socket's name in the data dir.
const CONTROL_SOCKET: &str = "control.sock";

/// Serves the planner link on the Unix socket `path` (mode 0600: only the daemon's user),
/// one link per connection, so a second client (an operator's `apache-ctl --socket ...
/// estop`) is heard while another holds the serial link.
fn control_socket(
    path: &std::path::Path,
    daemon: Arc<apache_daemon::DaemonHandle>,
) -> anyhow::Result<tokio::task::JoinHandle<()>> {
    use std::os::unix::fs::PermissionsExt;
    // A socket left by a daemon that was killed: nobody serves it any more.
    match std::fs::remove_file(path) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => return Err(e).with_context(|| format!("removing {}", path.display())),
    }
    let listener = tokio::net::UnixListener::bind(path)
        .with_context(|| format!("binding the control socket {}", path.display()))?;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o600))
        .with_context(|| format!("restricting {}", path.display()))?;
    tracing::info!(path = %path.display(), "control socket");
    Ok(tokio::spawn(async move {
        while let Ok((s, _)) = listener.accept().await {
            tracing::info!("planner connected over the control socket");
            daemon.serve_planner(s);
        }
    }))
}

fn announce(
    serial: Option<&str>,
    tcp: Option<&str>,
    foxglove: Option<&str>,
    sock: &std::path::Path,
) -> anyhow::Result<()> {
    let mut line = serde_json::json!({
        "planner_serial": serial,
        "control_socket": sock.display().to_string(),
    });
    if let Some(t) = tcp {
        line["planner_tcp"] = serde_json::Value::String(t.to_string());
    }
    if let Some(f) = foxglove {
        line["foxglove"] = serde_json::Value::String(f.to_string());
    }
    let mut out = std::io::stdout().lock();
    writeln!(out, "{line}")?;
    out.flush()?;
    Ok(())
}

async fn wait_for_signal() {
    let mut term = match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
        Ok(s) => s,
        Err(_) => {
            let _ = tokio::signal::ctrl_c().await;
            return;
        }
    };
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {}
        _ = term.recv() => {}
    }
    tracing::info!("signal received; shutting down");
}
