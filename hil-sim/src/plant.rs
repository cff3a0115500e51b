//! The simulated PTU plant: per axis a DC motor behind an H-bridge, a gearbox, the load's
//! inertia with viscous and Coulomb friction (plus a gravity unbalance on tilt), a quadrature
//! encoder, a half-moon home flag, end-of-travel switches and hard stops.
//!
//! Integration is semi-implicit Euler at a fixed step (default 10 kHz). The motor's
//! electrical time constant (L/R ≈ 0.3 ms) is far below the mechanical one (≈ 5 ms), so the
//! current is quasi-static, `i = (v − Ke·N·ω) / R`, and the back-EMF damping is integrated
//! implicitly: stable at any step, deterministic, and cheap (a few tens of ns per step).
//!
//! Units: angles in degrees at the interface, radians inside; load-side torques in N·m.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Physical parameters of one axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisParams {
    /// Motor winding resistance, Ω.
    pub r_ohm: f64,
    /// Motor torque constant, N·m/A (equal to the back-EMF constant in SI units).
    pub kt: f64,
    /// Motor back-EMF constant, V·s/rad.
    pub ke: f64,
    /// Gear ratio (motor turns per axis turn).
    pub gear: f64,
    /// Inertia at the axis (load plus reflected rotor), kg·m².
    pub inertia: f64,
    /// Viscous friction at the axis, N·m·s/rad.
    pub viscous: f64,
    /// Coulomb (and breakaway) friction at the axis, N·m.
    pub coulomb: f64,
    /// Gravity unbalance: torque `−unbalance · cos(angle)` at the axis, N·m.
    pub unbalance: f64,
    /// H-bridge supply, V.
    pub supply_v: f64,
    /// Encoder counts per degree at the axis (quadrature included).
    pub counts_per_deg: f64,
    /// Angle of the home flag's edge (active above), degrees.
    pub home_edge_deg: f64,
    /// End-of-travel switch positions `(negative, positive)`, degrees.
    pub limit_switch_deg: (f64, f64),
    /// Hard stop positions `(negative, positive)`, degrees.
    pub hard_stop_deg: (f64, f64),
    /// Angle at power-up, degrees (the encoder counts from zero there).
    pub initial_deg: f64,
}

impl AxisParams {
    /// A pan axis: 60°/s at ~70 % duty on 24 V, accelerations of thousands of °/s².
    pub fn pan() -> Self {
        Self {
            r_ohm: 3.0,
            kt: 0.1509,
            ke: 0.1509,
            gear: 100.0,
            inertia: 0.32,
            viscous: 1.0,
            coulomb: 4.0,
            unbalance: 0.0,
            supply_v: 24.0,
            counts_per_deg: 1000.0,
            home_edge_deg: 0.0,
            limit_switch_deg: (-175.0, 175.0),
            hard_stop_deg: (-178.0, 178.0),
            initial_deg: 23.4,
        }
    }

    /// A tilt axis: lighter, with a small gravity unbalance, ±65° switches.
    pub fn tilt() -> Self {
        Self {
            inertia: 0.22,
            unbalance: 1.5,
            limit_switch_deg: (-65.0, 65.0),
            hard_stop_deg: (-68.0, 68.0),
            initial_deg: -7.9,
            ..Self::pan()
        }
    }

    /// Steady-state speed at `duty` (ignoring gravity), degrees per second.
    pub fn steady_speed_deg_s(&self, duty: f64) -> f64 {
        // N·Kt·(V − N·Ke·ω)/R = Tc + b·ω  →  ω = (N·Kt·V/R − Tc) / (N²·Kt·Ke/R + b)
        let nk = self.gear * self.kt / self.r_ohm;
        let w =
            (nk * duty * self.supply_v - self.coulomb) / (nk * self.gear * self.ke + self.viscous);
        w.max(0.0).to_degrees()
    }
}

/// Configuration of the plant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantConfig {
    /// Pan (0) and tilt (1).
    pub axes: [AxisParams; 2],
    /// Integration rate, Hz (at least 5 kHz).
    pub rate_hz: f64,
    /// Standard deviation of encoder noise, counts (0 = none).
    pub encoder_noise_counts: f64,
}

impl Default for PlantConfig {
    fn default() -> Self {
        Self {
            axes: [AxisParams::pan(), AxisParams::tilt()],
            rate_hz: 10_000.0,
            encoder_noise_counts: 0.0,
        }
    }
}

/// State of one simulated axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisSim {
    /// Parameters.
    pub params: AxisParams,
    /// Angle, radians.
    pub angle: f64,
    /// Angular velocity, rad/s.
    pub omega: f64,
    /// Signed duty commanded by the firmware, `-1..=1`.
    pub duty: f64,
    /// H-bridge enabled.
    pub enabled: bool,
    /// Motor current, A (diagnostic).
    pub current: f64,
    /// Fault: the axis is mechanically blocked.
    pub stalled: bool,
    /// Fault: the encoder output is frozen.
    pub encoder_failed: bool,
    /// Counts shown while the encoder is failed.
    frozen_counts: i32,
    /// Encoder zero: the angle at power-up.
    encoder_origin: f64,
    /// Last encoder output.
    counts: i32,
}

impl AxisSim {
    fn new(params: AxisParams) -> Self {
        let angle = params.initial_deg.to_radians();
        Self {
            params,
            angle,
            omega: 0.0,
            duty: 0.0,
            enabled: false,
            current: 0.0,
            stalled: false,
            encoder_failed: false,
            frozen_counts: 0,
            encoder_origin: angle,
            counts: 0,
        }
    }

    /// Angle, degrees.
    pub fn angle_deg(&self) -> f64 {
        self.angle.to_degrees()
    }

    /// Home flag active.
    pub fn home(&self) -> bool {
        self.angle_deg() >= self.params.home_edge_deg
    }

    /// Negative end-of-travel switch active.
    pub fn limit_neg(&self) -> bool {
        self.angle_deg() <= self.params.limit_switch_deg.0
    }

    /// Positive end-of-travel switch active.
    pub fn limit_pos(&self) -> bool {
        self.angle_deg() >= self.params.limit_switch_deg.1
    }

    /// The encoder's count output.
    pub fn counts(&self) -> i32 {
        self.counts
    }

    fn step(&mut self, h: f64) {
        let p = &self.params;
        let n = p.gear;
        let ext = -p.unbalance * self.angle.cos();
        // Implicit back-EMF damping: torque = drive − damping·ω.
        let (drive, damping) = if self.enabled {
            let v = self.duty.clamp(-1.0, 1.0) * p.supply_v;
            (
                n * p.kt * v / p.r_ohm + ext,
                n * n * p.kt * p.ke / p.r_ohm + p.viscous,
            )
        } else {
            // Bridge off: the winding is open, no current, the axis coasts.
            (ext, p.viscous)
        };
        let m = p.inertia / h;
        let w = if self.stalled {
            0.0
        } else if self.omega != 0.0 {
            let s = self.omega.signum();
            let w = (m * self.omega + drive - p.coulomb * s) / (m + damping);
            // Friction can stop the axis but never reverse it within a step.
            if w * s < 0.0 {
                0.0
            } else {
                w
            }
        } else if drive.abs() <= p.coulomb {
            0.0
        } else {
            (drive - p.coulomb * drive.signum()) / (m + damping)
        };
        self.omega = w;
        self.current = if self.enabled {
            (self.duty.clamp(-1.0, 1.0) * p.supply_v - p.ke * n * w) / p.r_ohm
        } else {
            0.0
        };
        self.angle += w * h;
        let (lo, hi) = (
            p.hard_stop_deg.0.to_radians(),
            p.hard_stop_deg.1.to_radians(),
        );
        if self.angle > hi {
            self.angle = hi;
            self.omega = self.omega.min(0.0);
        } else if self.angle < lo {
            self.angle = lo;
            self.omega = self.omega.max(0.0);
        }
    }

    fn update_encoder(&mut self, noise: f64) {
        if self.encoder_failed {
            self.counts = self.frozen_counts;
            return;
        }
        let c = ((self.angle - self.encoder_origin).to_degrees() * self.params.counts_per_deg
            + noise)
            .floor();
        // `as` saturates: no angle can wrap the counter here.
        self.counts = c as i32;
        self.frozen_counts = self.counts;
    }
}

/// The two-axis plant.
#[derive(Debug, Clone)]
pub struct Plant {
    cfg: PlantConfig,
    /// Pan (0) and tilt (1).
    pub axes: [AxisSim; 2],
    /// E-stop button pressed.
    pub estop_pressed: bool,
    h: f64,
    rng: ChaCha8Rng,
}

impl Plant {
    /// A plant at rest at the configured initial angles; `seed` drives the encoder noise.
    pub fn new(cfg: PlantConfig, seed: u64) -> Self {
        let rate = if cfg.rate_hz.is_finite() {
            cfg.rate_hz.max(5_000.0)
        } else {
            10_000.0
        };
        let mut p = Self {
            cfg,
            axes: [AxisSim::new(cfg.axes[0]), AxisSim::new(cfg.axes[1])],
            estop_pressed: false,
            h: 1.0 / rate,
            rng: ChaCha8Rng::seed_from_u64(seed),
        };
        p.update_encoders();
        p
    }

    /// The integration step, seconds.
    pub fn step_s(&self) -> f64 {
        self.h
    }

    /// The configuration.
    pub fn config(&self) -> &PlantConfig {
        &self.cfg
    }

    /// Advances the plant by one integration step.
    pub fn step(&mut self) {
        for ax in &mut self.axes {
            ax.step(self.h);
        }
    }

    /// Refreshes the encoder outputs from the angles (the firmware samples these).
    pub fn update_encoders(&mut self) {
        let sigma = self.cfg.encoder_noise_counts;
        for i in 0..2 {
            let noise = if sigma > 0.0 {
                // Box-Muller keeps the dependency surface small and the stream seeded.
                let u1: f64 = self.rng.random_range(f64::EPSILON..1.0);
                let u2: f64 = self.rng.random();
                sigma * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
            } else {
                0.0
            };
            self.axes[i].update_encoder(noise);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seventy_percent_duty_gives_about_sixty_deg_per_s() {
        let p = AxisParams::pan();
        let v = p.steady_speed_deg_s(0.7);
        assert!((v - 60.0).abs() < 3.0, "{v}");
        // And the integrator agrees with the closed form.
        let mut plant = Plant::new(PlantConfig::default(), 1);
        plant.axes[0].enabled = true;
        plant.axes[0].duty = 0.7;
        for _ in 0..10_000 {
            plant.step();
        }
        let w = plant.axes[0].omega.to_degrees();
        assert!((w - v).abs() < 0.1, "{w} vs {v}");
    }

    #[test]
    fn acceleration_is_ample_and_stops_hold() {
        let mut plant = Plant::new(PlantConfig::default(), 1);
        plant.axes[0].enabled = true;
        plant.axes[0].duty = 1.0;
        // 120°/s² needs 0.25 s to 30°/s; the motor gets there far sooner.
        for _ in 0..500 {
            plant.step();
        }
        assert!(plant.axes[0].omega.to_degrees() > 30.0);
        for _ in 0..100_000 {
            plant.step();
        }
        assert!((plant.axes[0].angle_deg() - 178.0).abs() < 1e-9);
        assert!(plant.axes[0].limit_pos() && plant.axes[0].home());
    }

    #[test]
    fn stiction_holds_at_small_duty_and_stall_blocks() {
        let mut plant = Plant::new(PlantConfig::default(), 1);
        let a0 = plant.axes[0].angle;
        plant.axes[0].enabled = true;
        plant.axes[0].duty = 0.01;
        for _ in 0..1000 {
            plant.step();
        }
        assert_eq!(plant.axes[0].angle, a0);
        plant.axes[0].stalled = true;
        plant.axes[0].duty = 1.0;
        for _ in 0..1000 {
            plant.step();
        }
        assert_eq!(plant.axes[0].angle, a0);
    }
}
