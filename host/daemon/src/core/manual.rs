//! Manual motion requests: `Home`, `GoTo`, `Stop`, `EStop` and `ClearEStop`. `Home` and
//! `GoTo` move through the motion gate ([`crate::motion`]) in a background task that `Stop`
//! and E-stop abort.

use std::sync::Arc;
use std::time::Duration;

use apache_protocol::planner::{nack, HeadFault, HeadState, NackCode, ResponseBody};
use apache_protocol::ptu::{PanTilt, PtuCommand};
use tokio::task::JoinHandle;

use super::{ok, ptu_nack};
use crate::motion::HOMING_TIMEOUT;
use crate::state::{Control, Inner};

/// How long one `GoTo` leg may take to arrive.
const GOTO_LEG_TIMEOUT: Duration = Duration::from_secs(30);

impl Inner {
    /// Makes `task` the manual motion, aborting the one before it.
    fn set_manual(&self, task: JoinHandle<()>) {
        self.track(task.abort_handle());
        if let Ok(mut st) = self.st.lock() {
            if let Some(old) = st.manual.replace(task) {
                old.abort();
            }
        }
    }

    pub(super) async fn home(self: &Arc<Self>) -> ResponseBody {
        if let Err(n) = self.require_idle() {
            return n.into();
        }
        if let Err(e) = self.motion.home().await {
            return ptu_nack(e);
        }
        self.set_state(HeadState::Homing);
        let me = self.clone();
        let task = tokio::spawn(async move {
            let r = me.motion.wait_homed(HOMING_TIMEOUT).await;
            if r.is_err() {
                me.fault(HeadFault::PtuFault, true, "homing did not finish");
            }
            me.transition(HeadState::Homing, HeadState::Idle);
        });
        self.set_manual(task);
        ok()
    }

    pub(super) async fn goto(self: &Arc<Self>, target: PanTilt, speed: u32) -> ResponseBody {
        let to = {
            let (p, t) = target.to_deg();
            [p, t]
        };
        if let Err(e) = self.motion.safety().check_point(to) {
            return nack(NackCode::OutOfLimits, &e.to_string());
        }
        let max = self.motion.max_vel();
        if speed > max {
            return nack(NackCode::OutOfLimits, "speed above the PTU's limit");
        }
        if let Err(n) = self.require_idle() {
            return n.into();
        }
        if !self.motion.homed() {
            return nack(NackCode::InvalidState, "PTU not homed");
        }
        let Some(from) = self.motion.pose() else {
            return nack(NackCode::DeviceFault, "no PTU telemetry");
        };
        let route = match self.motion.route(from, to) {
            Ok(r) => r,
            Err(e) => return nack(NackCode::OutOfLimits, &e.to_string()),
        };
        let vel = if speed == 0 { max } else { speed };
        // The first leg is commanded now so a refusal reaches the planner.
        if let Err(e) = self.motion.move_to(route[0], vel).await {
            return ptu_nack(e);
        }
        let motion = self.motion.clone();
        let task = tokio::spawn(async move {
            for (i, p) in route.iter().enumerate() {
                if i > 0 && motion.move_to(*p, vel).await.is_err() {
                    return;
                }
                let t0 = tokio::time::Instant::now();
                if motion.wait_at(t0, GOTO_LEG_TIMEOUT, *p, 0.2).await.is_err() {
                    return;
                }
            }
        });
        self.set_manual(task);
        ok()
    }

    /// Cancels any manual motion and pauses a running job: what Stop and E-stop share.
    fn halt_and_pause(&self) {
        if let Ok(mut st) = self.st.lock() {
            if let Some(m) = st.manual.take() {
                m.abort();
            }
            if let Some(a) = &st.active {
                a.switch(Control::Run, Control::Pause);
            }
        }
    }

    pub(super) async fn stop(self: &Arc<Self>) -> ResponseBody {
        self.halt_and_pause();
        self.transition(HeadState::Homing, HeadState::Idle);
        match self.motion.stop().await {
            Ok(()) => ok(),
            Err(e) => ptu_nack(e),
        }
    }

    pub(super) async fn estop(self: &Arc<Self>) -> ResponseBody {
        self.halt_and_pause();
        self.set_state(HeadState::EStop);
        // Latched here whatever the link says, and in the firmware, where it survives this
        // daemon; a plain stop is the fallback if the latch did not get through.
        if self.devices.ptu.command(PtuCommand::EStop).await.is_err() {
            let _ = self.motion.stop().await;
        }
        ok()
    }

    pub(super) async fn clear_estop(self: &Arc<Self>) -> ResponseBody {
        let s = self.state();
        if !matches!(s, HeadState::EStop | HeadState::Fault) {
            return nack(NackCode::InvalidState, "no E-stop or fault latched");
        }
        // The firmware's E-stop latch first (only `ClearEStop` clears it), then any fault.
        for cmd in [PtuCommand::ClearEStop, PtuCommand::ClearFault] {
            if let Err(e) = self.devices.ptu.command(cmd).await {
                return ptu_nack(e);
            }
        }
        self.fault(HeadFault::PtuFault, false, "");
        let paused = self.st.lock().map(|s| s.active.is_some()).unwrap_or(false);
        self.set_state(if paused {
            HeadState::Paused
        } else {
            HeadState::Idle
        });
        ok()
    }
}
