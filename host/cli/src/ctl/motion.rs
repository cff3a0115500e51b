//! `apache-ctl home | goto | stop | estop | clear`: motion commands answered at once.

use apache_client::PlannerClient;

use super::ok;
use crate::args;

/// Arguments of `apache-ctl goto`.
#[derive(clap::Args, Debug)]
pub struct GotoArgs {
    /// Pan, degrees (positive = left).
    #[arg(value_parser = args::angle, allow_hyphen_values = true)]
    pub pan: f64,
    /// Tilt, degrees (positive = up).
    #[arg(value_parser = args::angle, allow_hyphen_values = true)]
    pub tilt: f64,
    /// Speed, degrees per second, above zero (default: full speed).
    #[arg(long, value_parser = args::positive)]
    pub speed: Option<f64>,
}

/// Runs `apache-ctl home`.
pub async fn home(client: &PlannerClient, json: bool) -> anyhow::Result<u8> {
    client.home().await?;
    ok(json, "homing")
}

/// Runs `apache-ctl goto`.
pub async fn goto(client: &PlannerClient, args: GotoArgs, json: bool) -> anyhow::Result<u8> {
    // 0 on the wire asks for the PTU's full speed.
    client
        .goto(args.pan, args.tilt, args.speed.unwrap_or(0.0))
        .await?;
    ok(json, "moving")
}

/// Runs `apache-ctl stop`.
pub async fn stop(client: &PlannerClient, json: bool) -> anyhow::Result<u8> {
    client.stop().await?;
    ok(json, "stopped")
}

/// Runs `apache-ctl estop`.
pub async fn estop(client: &PlannerClient, json: bool) -> anyhow::Result<u8> {
    client.estop().await?;
    ok(json, "emergency stop latched")
}

/// Runs `apache-ctl clear`.
pub async fn clear(client: &PlannerClient, json: bool) -> anyhow::Result<u8> {
    client.clear_estop().await?;
    ok(json, "emergency stop cleared")
}
