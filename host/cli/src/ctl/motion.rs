//! `apache-ctl home | goto | stop | estop | clear`: motion commands answered at once.

use apache_client::PlannerClient;

use super::ok;

/// Arguments of `apache-ctl goto`.
#[derive(clap::Args, Debug)]
pub struct GotoArgs {
    /// Pan, degrees (positive = left).
    pub pan: f64,
    /// Tilt, degrees (positive = up).
    pub tilt: f64,
    /// Speed, degrees per second (default: full speed).
    #[arg(long, default_value_t = 0.0)]
    pub speed: f64,
}

/// Runs `apache-ctl home`.
pub async fn home(client: &PlannerClient, json: bool) -> anyhow::Result<u8> {
    client.home().await?;
    ok(json, "homing")
}

/// Runs `apache-ctl goto`.
pub async fn goto(client: &PlannerClient, args: GotoArgs, json: bool) -> anyhow::Result<u8> {
    client.goto(args.pan, args.tilt, args.speed).await?;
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
