//! Firmware in the loop: the real `apache-firmware` [`Controller`] driving the simulated
//! [`Plant`] through embedded-hal implementations of its hardware traits.
//!
//! The simulated peripherals ([`SimPwm`], [`SimPin`], [`SimEncoder`], [`SimSerial`],
//! [`SimCan`]) are plain registers owned by the controller, as real peripherals are; the
//! simulator reaches them through `Controller::hardware_mut`, so a `SimPtu` is `Send` and
//! needs no shared cells. Every millisecond of simulated time the plant's sensor outputs
//! are latched into the input peripherals, the controller's `step` runs (a simulated 1 kHz
//! timer interrupt), and its outputs drive the plant for the next millisecond (zero-order
//! hold), while the plant integrates at its own fixed rate.
//!
//! ```
//! use apache_hil_sim::ptu::{SimPtu, SimPtuConfig};
//! let mut ptu = SimPtu::new(SimPtuConfig::default());
//! ptu.step(0.5);
//! assert!((ptu.time_s() - 0.5).abs() < 1e-9);
//! ```

use std::collections::VecDeque;
use std::convert::Infallible;

use apache_firmware::{
    AxisHw, CanBus, Config, ConfigError, Controller, Encoder, Hardware, QueueSerial, RamStore,
};
use apache_protocol::can::CanFrame;
use apache_protocol::ptu::Limits;
use embedded_hal::digital::{ErrorType as PinErrorType, InputPin, OutputPin};
use embedded_hal::pwm::{ErrorType as PwmErrorType, SetDutyCycle};

use crate::plant::{Plant, PlantConfig};

/// Firmware control period, seconds.
const FIRMWARE_DT: f64 = 1e-3;
/// PWM resolution of the simulated timers.
const PWM_MAX: u16 = 10_000;
/// Bytes the simulated UART buffers each way; towards the host, before it reports "not
/// ready" (only a host that stops draining it fills it).
const SERIAL_TX_CAP: usize = 1 << 16;
/// Frames the simulated CAN controller queues towards the host.
const CAN_TX_CAP: usize = 1024;

/// A simulated PWM channel: holds the compare value the firmware set.
#[derive(Debug, Clone, Default)]
pub struct SimPwm {
    /// Compare value, `0..=PWM_MAX`.
    pub duty: u16,
}

impl PwmErrorType for SimPwm {
    type Error = Infallible;
}

impl SetDutyCycle for SimPwm {
    fn max_duty_cycle(&self) -> u16 {
        PWM_MAX
    }
    fn set_duty_cycle(&mut self, duty: u16) -> Result<(), Infallible> {
        self.duty = duty.min(PWM_MAX);
        Ok(())
    }
}

/// A simulated GPIO pin (input or output): its level.
#[derive(Debug, Clone, Default)]
pub struct SimPin {
    /// Pin level (true = high).
    pub high: bool,
}

impl PinErrorType for SimPin {
    type Error = Infallible;
}

impl InputPin for SimPin {
    fn is_high(&mut self) -> Result<bool, Infallible> {
        Ok(self.high)
    }
    fn is_low(&mut self) -> Result<bool, Infallible> {
        Ok(!self.high)
    }
}

impl OutputPin for SimPin {
    fn set_low(&mut self) -> Result<(), Infallible> {
        self.high = false;
        Ok(())
    }
    fn set_high(&mut self) -> Result<(), Infallible> {
        self.high = true;
        Ok(())
    }
}

/// A simulated quadrature counter: the count latched from the plant.
#[derive(Debug, Clone, Default)]
pub struct SimEncoder {
    /// Current count.
    pub count: i32,
}

impl Encoder for SimEncoder {
    fn counts(&mut self) -> i32 {
        self.count
    }
}

/// The simulated UART: the firmware's byte-queue port (non-blocking: the firmware checks
/// readiness first), holding up to 64 KiB each way.
pub type SimSerial = QueueSerial<SERIAL_TX_CAP>;

/// The simulated CAN controller (frame queues).
#[derive(Debug, Clone, Default)]
pub struct SimCan {
    /// Frames from the host.
    pub rx: VecDeque<CanFrame>,
    /// Frames from the firmware.
    pub tx: VecDeque<CanFrame>,
}

impl CanBus for SimCan {
    type Frame = CanFrame;
    fn receive(&mut self) -> Option<CanFrame> {
        self.rx.pop_front()
    }
    fn transmit(&mut self, frame: &CanFrame) -> bool {
        if self.tx.len() >= CAN_TX_CAP {
            return false;
        }
        self.tx.push_back(*frame);
        true
    }
}

/// One simulated axis as the firmware sees it.
pub type SimAxisHw = AxisHw<SimPwm, SimPin, SimEncoder, SimPin>;
/// The firmware controller instantiated on the simulated peripherals, with a RAM store
/// standing in for the board's non-volatile memory (kept across [`SimPtu::reset`]).
pub type SimController = Controller<SimAxisHw, SimAxisHw, SimPin, SimSerial, SimCan, RamStore>;

/// Configuration of a [`SimPtu`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimPtuConfig {
    /// Seed of the plant's random streams (encoder noise).
    pub seed: u64,
    /// Soft and motion limits at power-up (override `firmware.limits`); they must lie
    /// within `firmware.envelope`, the simulated PTU's build-time envelope (by default the
    /// Apache PTU's: pan ±170°, tilt ±60°, 60 °/s, 120 °/s²), which no link message widens.
    pub limits: Limits,
    /// CAN node id (overrides `firmware.node_id`).
    pub node_id: u8,
    /// Plant parameters.
    pub plant: PlantConfig,
    /// Firmware configuration (its `link_key` is the PTU link's key, provisioned as at
    /// flash time).
    pub firmware: Config,
}

impl Default for SimPtuConfig {
    fn default() -> Self {
        let firmware = Config::default();
        Self {
            seed: 0,
            limits: firmware.limits,
            node_id: firmware.node_id,
            plant: PlantConfig::default(),
            firmware,
        }
    }
}

impl SimPtuConfig {
    /// Provisions the PTU link's `key` into the firmware (as a board's flash config would):
    /// the firmware then runs only frames the host signed with it.
    pub fn provision_key(&mut self, key: &apache_protocol::sign::Key) {
        self.firmware.link_key = Some(apache_firmware::LinkKey(*key.as_bytes()));
    }
}

/// Why a [`SimPtu`] could not be built.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum SimPtuError {
    /// The firmware rejected its configuration.
    #[error("invalid firmware configuration: {0}")]
    Firmware(ConfigError),
}

/// The PTU: plant plus firmware, advanced in simulated time.
pub struct SimPtu {
    plant: Plant,
    ctl: SimController,
    /// The firmware configuration, to restart it with after a reset.
    fw: Config,
    /// Firmware resets so far.
    resets: u32,
    /// Plant substeps per firmware step.
    sub_per_tick: u64,
    /// Plant substeps done.
    substeps: u64,
    /// Simulated time not yet integrated (less than one substep).
    carry_s: f64,
}

impl std::fmt::Debug for SimPtu {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimPtu")
            .field("time_s", &self.time_s())
            .field("pose_deg", &self.pose_deg())
            .finish()
    }
}

impl SimPtu {
    /// A PTU at power-up (unhomed). Panics if `cfg.firmware` is invalid; see [`Self::try_new`].
    pub fn new(cfg: SimPtuConfig) -> Self {
        match Self::try_new(cfg) {
            Ok(p) => p,
            Err(e) => panic!("SimPtu::new: {e}"),
        }
    }

    /// A PTU at power-up, or why the configuration is invalid.
    pub fn try_new(cfg: SimPtuConfig) -> Result<Self, SimPtuError> {
        let mut fw = cfg.firmware;
        fw.limits = cfg.limits;
        fw.node_id = cfg.node_id;
        let mut plant = Plant::new(cfg.plant, cfg.seed);
        // Round the integration rate to a whole number of substeps per millisecond.
        let sub = (FIRMWARE_DT / plant.step_s()).round().max(5.0) as u64;
        plant = Plant::new(
            PlantConfig {
                rate_hz: sub as f64 / FIRMWARE_DT,
                ..cfg.plant
            },
            cfg.seed,
        );
        let mut hw = sim_hardware();
        latch_inputs(&plant, &mut hw);
        let ctl =
            Controller::with_store(fw, hw, RamStore::default()).map_err(SimPtuError::Firmware)?;
        Ok(Self {
            plant,
            ctl,
            fw,
            resets: 0,
            sub_per_tick: sub,
            substeps: 0,
            carry_s: 0.0,
        })
    }

    /// Advances simulated time by `dt_s`: the plant integrates at its fixed rate and the
    /// firmware steps every millisecond (fractions carry over to the next call).
    pub fn step(&mut self, dt_s: f64) {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return;
        }
        let h = self.plant.step_s();
        self.carry_s += dt_s;
        // The small epsilon keeps dt = k·h from losing a substep to rounding.
        let n = ((self.carry_s + 1e-12) / h).floor() as u64;
        self.carry_s = (self.carry_s - n as f64 * h).max(0.0);
        for _ in 0..n {
            if self.substeps.is_multiple_of(self.sub_per_tick) {
                self.tick();
            }
            self.plant.step();
            self.substeps += 1;
        }
    }

    /// One firmware period: latch the sensors, run the controller, apply its outputs.
    fn tick(&mut self) {
        self.plant.update_encoders();
        latch_inputs(&self.plant, self.ctl.hardware_mut());
        self.ctl.step(FIRMWARE_DT as f32);
        let hw = self.ctl.hardware();
        let [p, t] = &mut self.plant.axes;
        for (ax, io) in [(p, &hw.pan), (t, &hw.tilt)] {
            let mag = f64::from(io.pwm.duty) / f64::from(PWM_MAX);
            ax.duty = if io.dir.high { mag } else { -mag };
            ax.enabled = io.enable.high;
        }
    }

    /// Resets the firmware (a watchdog reset or power cycle of the controller board): its
    /// RAM state is lost (unhomed, no session, no keep-outs, limits back to their start-up
    /// values, the UART and CAN buffers emptied), the non-volatile store is kept. The
    /// mechanics stay where they are; the motors coast until the new firmware drives them.
    pub fn reset(&mut self) {
        let fw = self.fw;
        // The old controller is consumed; rebuilding it with the configuration it was built
        // with cannot fail, but if it did the PTU would keep the old one rather than vanish.
        // The controller is rebuilt by value; a stand-in holds its place meanwhile. The
        // configuration was validated when the PTU was built, so neither build fails.
        let Ok(stand_in) = Controller::with_store(fw, sim_hardware(), RamStore::default()) else {
            return;
        };
        let old = std::mem::replace(&mut self.ctl, stand_in);
        let (old_hw, store) = old.into_parts();
        // Fresh peripherals (buffers emptied, outputs off), the same store.
        let mut hw = sim_hardware();
        hw.estop = old_hw.estop;
        latch_inputs(&self.plant, &mut hw);
        match Controller::with_store(fw, hw, store) {
            Ok(ctl) => self.ctl = ctl,
            Err(e) => tracing::error!(error = %e, "firmware did not restart after a reset"),
        }
        self.resets = self.resets.saturating_add(1);
    }

    /// Firmware resets so far.
    pub fn resets(&self) -> u32 {
        self.resets
    }

    /// Queues serial bytes from the host.
    pub fn push_rx(&mut self, bytes: &[u8]) {
        self.ctl.hardware_mut().serial.rx.extend(bytes);
    }

    /// Moves the serial bytes the firmware wrote into `out`.
    pub fn drain_tx(&mut self, out: &mut Vec<u8>) {
        out.extend(self.ctl.hardware_mut().serial.tx.drain());
    }

    /// Queues a CAN frame from the host.
    pub fn push_can_rx(&mut self, frame: CanFrame) {
        self.ctl.hardware_mut().can.rx.push_back(frame);
    }

    /// Moves the CAN frames the firmware sent into `out`.
    pub fn drain_can_tx(&mut self, out: &mut Vec<CanFrame>) {
        out.extend(self.ctl.hardware_mut().can.tx.drain(..));
    }

    /// Actual mechanical angles `(pan, tilt)`, degrees.
    pub fn pose_deg(&self) -> (f64, f64) {
        let [p, t] = &self.plant.axes;
        (p.angle_deg(), t.angle_deg())
    }

    /// Actual angular velocities `(pan, tilt)`, degrees per second.
    pub fn velocity_deg_s(&self) -> (f64, f64) {
        let [p, t] = &self.plant.axes;
        (p.omega.to_degrees(), t.omega.to_degrees())
    }

    /// Simulated time since power-up, seconds.
    pub fn time_s(&self) -> f64 {
        self.substeps as f64 * self.plant.step_s()
    }

    /// Blocks (or frees) an axis mechanically (0 = pan, 1 = tilt; others are ignored).
    pub fn set_stall(&mut self, axis: usize, on: bool) {
        if let Some(a) = self.plant.axes.get_mut(axis) {
            a.stalled = on;
        }
    }

    /// Freezes (or restores) an axis's encoder output.
    pub fn set_encoder_fault(&mut self, axis: usize, on: bool) {
        if let Some(a) = self.plant.axes.get_mut(axis) {
            a.encoder_failed = on;
        }
    }

    /// Presses or releases the E-stop button.
    pub fn set_estop(&mut self, pressed: bool) {
        self.plant.estop_pressed = pressed;
    }

    /// The firmware controller (ground truth of its internal state, for tests).
    pub fn controller(&self) -> &SimController {
        &self.ctl
    }

    /// The plant (ground truth).
    pub fn plant(&self) -> &Plant {
        &self.plant
    }
}

/// The simulated peripherals of a board at power-up: outputs off, buffers empty.
fn sim_hardware() -> Hardware<SimAxisHw, SimAxisHw, SimPin, SimSerial, SimCan> {
    let axis = || {
        AxisHw::new(
            SimPwm::default(),
            SimPin::default(),
            SimPin::default(),
            SimEncoder::default(),
            SimPin::default(),
            SimPin::default(),
            SimPin::default(),
        )
    };
    Hardware {
        pan: axis(),
        tilt: axis(),
        estop: SimPin { high: true },
        serial: SimSerial::default(),
        can: SimCan::default(),
    }
}

/// Copies the plant's sensor outputs into the simulated input peripherals.
fn latch_inputs(plant: &Plant, hw: &mut Hardware<SimAxisHw, SimAxisHw, SimPin, SimSerial, SimCan>) {
    let [p, t] = &plant.axes;
    for (ax, io) in [(p, &mut hw.pan), (t, &mut hw.tilt)] {
        io.encoder.count = ax.counts();
        io.home.high = ax.home();
        io.limit_neg.high = ax.limit_neg();
        io.limit_pos.high = ax.limit_pos();
    }
    // Active low: the pin reads low while the button is pressed.
    hw.estop.high = !plant.estop_pressed;
}
