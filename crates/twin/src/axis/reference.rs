//! A verbatim copy of the full axis and circuit model as it was before the speed work
//! (2026-12), kept as the test reference: the optimised [`super::AxisModel`] must
//! reproduce it bit for bit on its exact paths, and within the stated tolerances on its
//! reduced (cruise) path.
#![allow(dead_code, clippy::all)]

use crate::axis::{JointLoad, PERIODS_PER_TICK, TickOutput};
use crate::electrical::{BridgeDrive, PeriodIntegrals, clarke, inverse_clarke};
use crate::params::AxisParams;

const SQRT3: f64 = 1.732_050_807_568_877_2;

/// Phase-to-neutral alpha-beta voltage of a bridge state (bit x = phase x connected to the rail).
fn state_voltage(bits: [bool; 3], rail_v: f64) -> [f64; 2] {
    let s = bits.map(|b| if b { 1.0 } else { 0.0 });
    let mean = (s[0] + s[1] + s[2]) / 3.0;
    clarke([
        rail_v * (s[0] - mean),
        rail_v * (s[1] - mean),
        rail_v * (s[2] - mean),
    ])
}

/// One constant-state interval of the period.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Interval {
    duration_s: f64,
    decay: f64,
    v: [f64; 2],
    high: [bool; 3],
}

/// The precomputed response of one axis's circuit to one PWM period with fixed duties (valid
/// for the whole tick: the firmware writes duties once per tick).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct RefPeriod {
    mode: Mode,
    r_ohm: f64,
    tau_s: f64,
    period_s: f64,
    /// exp(-T / tau).
    phi: f64,
    /// Current at the end of a period started from zero, from the voltages alone.
    g_v: [f64; 2],
    /// Period-mean applied voltage.
    v_avg: [f64; 2],
    intervals: [Interval; 8],
    sample: SamplePoint,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Mode {
    Pwm,
    Brake,
    Off,
}

#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct SamplePoint {
    phi_s: f64,
    g_vs: [f64; 2],
    high: [bool; 3],
}

impl RefPeriod {
    /// The period for `drive` on an axis with `params`.
    pub(crate) fn new(params: &AxisParams, drive: BridgeDrive) -> Self {
        let r_ohm = params.circuit_resistance_ohm();
        let tau_s = params.electrical_time_constant_s();
        let period_s = 1.0 / params.drive.pwm_hz;
        let phi = (-period_s / tau_s).exp();
        let mut p = Self {
            mode: Mode::Brake,
            r_ohm,
            tau_s,
            period_s,
            phi,
            g_v: [0.0; 2],
            v_avg: [0.0; 2],
            intervals: [Interval::default(); 8],
            sample: SamplePoint {
                phi_s: 1.0,
                ..SamplePoint::default()
            },
        };
        match drive {
            BridgeDrive::Off => p.mode = Mode::Off,
            BridgeDrive::Brake => {
                p.intervals[0] = Interval {
                    duration_s: period_s,
                    decay: phi,
                    v: [0.0; 2],
                    high: [false; 3],
                };
            }
            BridgeDrive::Pwm { duty, signal_at } => {
                p.mode = Mode::Pwm;
                p.build_pwm(params.drive.rail_v, duty, signal_at);
            }
        }
        p
    }

    fn build_pwm(&mut self, rail_v: f64, duty: [f64; 3], signal_at: f64) {
        let d = duty.map(|x| {
            if x.is_finite() {
                x.clamp(0.0, 1.0)
            } else {
                0.0
            }
        });
        let mut order = [0usize, 1, 2];
        order.sort_by(|&a, &b| d[a].total_cmp(&d[b]));
        let [lo, mid, hi] = order;
        let half = 0.5 * self.period_s;
        // Up-count states, counter fraction rising: 111 until d_lo, then lo drops, etc.
        let bounds = [0.0, d[lo], d[mid], d[hi], 1.0];
        let mut high = [true; 3];
        let mut up = [Interval::default(); 4];
        for (k, iv) in up.iter_mut().enumerate() {
            if k > 0 {
                high[order[k - 1]] = false;
            }
            let duration_s = (bounds[k + 1] - bounds[k]).max(0.0) * half;
            *iv = Interval {
                duration_s,
                decay: (-duration_s / self.tau_s).exp(),
                v: state_voltage(high, rail_v),
                high,
            };
        }
        for (k, iv) in up.iter().enumerate() {
            self.intervals[k] = *iv;
            self.intervals[7 - k] = *iv;
        }
        let mut i = [0.0; 2];
        for iv in &self.intervals {
            i = step(i, iv, [0.0; 2], self.r_ohm);
        }
        self.g_v = i;
        let mut v_avg = [0.0; 2];
        for iv in &self.intervals {
            v_avg[0] += iv.v[0] * iv.duration_s;
            v_avg[1] += iv.v[1] * iv.duration_s;
        }
        self.v_avg = v_avg.map(|x| x / self.period_s);
        // Response from the period start to the signal sample instant.
        let t_s = signal_at.clamp(0.0, 1.0) * half;
        let mut i = [0.0; 2];
        let mut elapsed = 0.0;
        let mut phi_s = 1.0;
        let mut high_s = [false; 3];
        for iv in &up {
            let dt = (t_s - elapsed).min(iv.duration_s).max(0.0);
            let decay = (-dt / self.tau_s).exp();
            i = step(
                i,
                &Interval {
                    duration_s: dt,
                    decay,
                    ..*iv
                },
                [0.0; 2],
                self.r_ohm,
            );
            phi_s *= decay;
            if t_s >= elapsed && t_s <= elapsed + iv.duration_s {
                high_s = iv.high;
            }
            elapsed += iv.duration_s;
        }
        self.sample = SamplePoint {
            phi_s,
            g_vs: i,
            high: high_s,
        };
    }

    /// Period length, s.
    pub(crate) fn period_s(&self) -> f64 {
        self.period_s
    }

    /// Mean alpha-beta current over a period started at `i_start` with back-EMF `e`.
    pub(crate) fn mean_current(&self, i_start: [f64; 2], e: [f64; 2]) -> [f64; 2] {
        if self.mode == Mode::Off {
            return [0.0; 2];
        }
        let p0 = self.periodic_start(e);
        let k = self.tau_s * (1.0 - self.phi) / self.period_s;
        [0, 1].map(|n| (self.v_avg[n] - e[n]) / self.r_ohm + (i_start[n] - p0[n]) * k)
    }

    /// Current at the end of a period started at `i_start`.
    pub(crate) fn end_current(&self, i_start: [f64; 2], e: [f64; 2]) -> [f64; 2] {
        if self.mode == Mode::Off {
            return [0.0; 2];
        }
        let c = (1.0 - self.phi) / self.r_ohm;
        [0, 1].map(|n| self.phi * i_start[n] + self.g_v[n] - e[n] * c)
    }

    fn periodic_start(&self, e: [f64; 2]) -> [f64; 2] {
        let denom = 1.0 - self.phi;
        if denom < 1e-12 {
            return [0, 1].map(|n| (self.v_avg[n] - e[n]) / self.r_ohm);
        }
        [0, 1].map(|n| self.g_v[n] / denom - e[n] / self.r_ohm)
    }

    /// DC-link (shunt) current at the CDS signal instant of a period started at `i_start`:
    /// the sum of the currents of the phases connected to the rail at that instant.
    pub(crate) fn signal_dc_link(&self, i_start: [f64; 2], e: [f64; 2]) -> f64 {
        if self.mode != Mode::Pwm {
            return 0.0;
        }
        let s = &self.sample;
        let c = (1.0 - s.phi_s) / self.r_ohm;
        let i = [0, 1].map(|n| s.phi_s * i_start[n] + s.g_vs[n] - e[n] * c);
        dc_link(inverse_clarke(i), s.high)
    }

    /// Mean DC-link current, copper and switching integrals of a period started at `i_start`.
    pub(crate) fn integrals(&self, i_start: [f64; 2], e: [f64; 2]) -> PeriodIntegrals {
        if self.mode == Mode::Off {
            return PeriodIntegrals::default();
        }
        let n = if self.mode == Mode::Brake { 1 } else { 8 };
        let mut i = i_start;
        let mut out = PeriodIntegrals::default();
        for iv in self.intervals.iter().take(n) {
            let ss = [(iv.v[0] - e[0]) / self.r_ohm, (iv.v[1] - e[1]) / self.r_ohm];
            let d0 = [i[0] - ss[0], i[1] - ss[1]];
            let lin = self.tau_s * (1.0 - iv.decay);
            let quad = 0.5 * self.tau_s * (1.0 - iv.decay * iv.decay);
            // Integral of the alpha-beta current and of its square over the interval.
            let int_i = [
                ss[0] * iv.duration_s + d0[0] * lin,
                ss[1] * iv.duration_s + d0[1] * lin,
            ];
            let ss2 = ss[0] * ss[0] + ss[1] * ss[1];
            let cross = ss[0] * d0[0] + ss[1] * d0[1];
            let d2 = d0[0] * d0[0] + d0[1] * d0[1];
            let int_sq = ss2 * iv.duration_s + 2.0 * cross * lin + d2 * quad;
            out.mean_dc_link_a += dc_link(inverse_clarke(int_i), iv.high);
            // Sum of the three phase currents squared = 1.5 |i_ab|^2 (amplitude-invariant).
            out.mean_sum_sq_a2 += 1.5 * int_sq;
            let mid = step(
                i,
                &Interval {
                    duration_s: 0.5 * iv.duration_s,
                    decay: (-0.5 * iv.duration_s / self.tau_s).exp(),
                    ..*iv
                },
                e,
                self.r_ohm,
            );
            out.mean_abs_sum_a +=
                inverse_clarke(mid).iter().map(|x| x.abs()).sum::<f64>() * iv.duration_s;
            i = step(i, iv, e, self.r_ohm);
        }
        out.mean_dc_link_a /= self.period_s;
        out.mean_sum_sq_a2 /= self.period_s;
        out.mean_abs_sum_a /= self.period_s;
        out
    }
}

fn step(i0: [f64; 2], iv: &Interval, e: [f64; 2], r: f64) -> [f64; 2] {
    [0, 1].map(|n| {
        let ss = (iv.v[n] - e[n]) / r;
        ss + (i0[n] - ss) * iv.decay
    })
}

fn dc_link(phase: [f64; 3], high: [bool; 3]) -> f64 {
    phase
        .iter()
        .zip(high)
        .filter(|(_, h)| *h)
        .map(|(i, _)| *i)
        .sum()
}

/// The state and parameters of one axis.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct RefAxis {
    /// Parameters.
    pub(crate) params: AxisParams,
    /// Electrical angle of the rotor when the gear output is at joint zero, rad: the true
    /// alpha_hs0 the firmware's datum has to find.
    pub(crate) electrical_offset_rad: f64,
    rotor_rad: f64,
    rotor_rad_s: f64,
    joint_rad: f64,
    current_ab: [f64; 2],
    stuck: bool,
    last: Option<(BridgeDrive, JointLoad, TickOutput)>,
    period: Option<(BridgeDrive, RefPeriod)>,
    /// Ticks skipped by the steady-hold fast path.
    pub(crate) fast_ticks: u64,
    /// Ticks fully integrated.
    pub(crate) full_ticks: u64,
}

impl RefAxis {
    /// An axis at rest with the joint at `joint_deg` (gear centred in its backlash) and the
    /// given true rotor offset.
    pub(crate) fn new(params: AxisParams, joint_deg: f64, electrical_offset_rad: f64) -> Self {
        let joint_rad = joint_deg.to_radians();
        Self {
            params,
            electrical_offset_rad,
            rotor_rad: joint_rad * params.gear.ratio,
            rotor_rad_s: 0.0,
            joint_rad,
            current_ab: [0.0; 2],
            stuck: true,
            last: None,
            period: None,
            fast_ticks: 0,
            full_ticks: 0,
        }
    }

    /// Joint angle, degrees from the lower stop's nominal zero.
    pub(crate) fn joint_deg(&self) -> f64 {
        self.joint_rad.to_degrees()
    }

    /// Joint angle, rad.
    pub(crate) fn joint_rad(&self) -> f64 {
        self.joint_rad
    }

    /// Gear output angle (rotor / ratio), degrees.
    pub(crate) fn gear_output_deg(&self) -> f64 {
        (self.rotor_rad / self.params.gear.ratio).to_degrees()
    }

    /// Rotor electrical angle, rad (unwrapped).
    pub(crate) fn rotor_electrical_rad(&self) -> f64 {
        f64::from(self.params.motor.pole_pairs) * self.rotor_rad + self.electrical_offset_rad
    }

    /// Rotor speed, rad/s (mechanical).
    pub(crate) fn rotor_speed_rad_s(&self) -> f64 {
        self.rotor_rad_s
    }

    /// Phase current (alpha, beta) at the last period boundary, A.
    pub(crate) fn current_ab(&self) -> [f64; 2] {
        self.current_ab
    }

    /// True while the rotor is held by static friction.
    pub(crate) fn is_stuck(&self) -> bool {
        self.stuck
    }

    /// Puts the joint (and the rotor with it) at `joint_deg` at rest, e.g. after a power cycle.
    pub(crate) fn place(&mut self, joint_deg: f64) {
        let j = joint_deg.to_radians();
        let shift = j - self.joint_rad;
        self.joint_rad = j;
        self.rotor_rad += shift * self.params.gear.ratio;
        self.rotor_rad_s = 0.0;
        self.current_ab = [0.0; 2];
        self.stuck = true;
        self.last = None;
    }

    /// Sets the motor rail (the board's 6 V rail sags during a supply cut).
    pub(crate) fn set_rail_v(&mut self, rail_v: f64) {
        if (rail_v - self.params.drive.rail_v).abs() > 1e-9 {
            self.params.drive.rail_v = rail_v;
            self.period = None;
            self.last = None;
        }
    }

    /// Back-EMF (alpha, beta) at the present rotor state, V.
    fn back_emf(&self, sin_cos: (f64, f64)) -> [f64; 2] {
        let m = &self.params.motor;
        let amp = (2.0 / 3.0) * m.torque_constant_nm_per_a * self.rotor_rad_s;
        [-amp * sin_cos.0, amp * sin_cos.1]
    }

    /// Advances one 500 us tick with `drive` on the bridge and `load` on the joint.
    pub(crate) fn step_tick(&mut self, drive: BridgeDrive, load: JointLoad) -> TickOutput {
        if let Some((d, l, out)) = self.last
            && d == drive
            && l == load
            && self.stuck
        {
            self.fast_ticks += 1;
            return out;
        }
        let period = match self.period {
            Some((d, p)) if d == drive => p,
            _ => {
                let p = RefPeriod::new(&self.params, drive);
                self.period = Some((drive, p));
                p
            }
        };
        self.full_ticks += 1;
        let mut torque_sum = 0.0;
        let mut out = TickOutput::default();
        let start_state = (self.rotor_rad, self.current_ab);
        // One libm sin_cos per tick; within the tick the angle is advanced by exact rotation
        // with a 5th-order series of the (< 0.05 rad) per-period increment.
        let pp = f64::from(self.params.motor.pole_pairs);
        let mut sc = self.rotor_electrical_rad().sin_cos();
        for k in 0..PERIODS_PER_TICK {
            let e = self.back_emf(sc);
            if k + 1 == PERIODS_PER_TICK {
                out.signal_dc_link_a = period.signal_dc_link(self.current_ab, e);
                out.integrals = period.integrals(self.current_ab, e);
            }
            let mean = period.mean_current(self.current_ab, e);
            self.current_ab = period.end_current(self.current_ab, e);
            let kt = self.params.motor.torque_constant_nm_per_a;
            let torque = kt * (mean[1] * sc.1 - mean[0] * sc.0);
            torque_sum += torque;
            let before = self.rotor_rad;
            out.gear_torque_nm = self.mechanics(torque, &load, period.period_s());
            let d = pp * (self.rotor_rad - before);
            sc = if d.abs() < 0.05 {
                let d2 = d * d;
                let sd = d * (1.0 - d2 / 6.0 * (1.0 - d2 / 20.0));
                let cd = 1.0 - d2 / 2.0 * (1.0 - d2 / 12.0 * (1.0 - d2 / 30.0));
                (sc.0 * cd + sc.1 * sd, sc.1 * cd - sc.0 * sd)
            } else {
                self.rotor_electrical_rad().sin_cos()
            };
        }
        out.torque_nm = torque_sum / PERIODS_PER_TICK as f64;
        // A stuck rotor whose current has converged is a fixed point for the same inputs.
        let converged = (self.rotor_rad - start_state.0).abs() < 1e-15
            && (self.current_ab[0] - start_state.1[0]).abs() < 1e-12
            && (self.current_ab[1] - start_state.1[1]).abs() < 1e-12;
        self.last = if self.stuck && converged {
            Some((drive, load, out))
        } else {
            None
        };
        out
    }

    /// One mechanical sub-step of `dt` with electromagnetic torque `t_em`; returns the gear
    /// torque on the joint.
    fn mechanics(&mut self, t_em: f64, load: &JointLoad, dt: f64) -> f64 {
        let p = &self.params;
        let n = p.gear.ratio;
        let theta_g = self.rotor_rad / n;
        let omega_g = self.rotor_rad_s / n;
        let (joint, t_gear) = self.solve_joint(theta_g, omega_g, load);
        self.joint_rad = joint;
        // Reaction of the joint on the gear, referred to the motor, and the gear's loss as a
        // load-proportional Coulomb friction.
        let t_ext = -t_gear / n;
        let friction = p.motor.friction_nm
            + p.gear.no_load_torque_nm
            + (t_gear.abs() / n) * (1.0 / p.gear.efficiency - 1.0);
        let j = p.motor_side_inertia_kg_m2();
        let drive = t_em + t_ext - p.motor.viscous_nm_s * self.rotor_rad_s;
        if self.stuck || self.rotor_rad_s == 0.0 {
            if drive.abs() <= friction {
                self.rotor_rad_s = 0.0;
                self.stuck = true;
                return t_gear;
            }
            self.stuck = false;
            self.rotor_rad_s += dt / j * (drive - friction * drive.signum());
        } else {
            let w0 = self.rotor_rad_s;
            let w1 = w0 + dt / j * (drive - friction * w0.signum());
            if w1 * w0 < 0.0 {
                // Friction stops the rotor within the step (it cannot reverse it).
                let rest = drive.abs() <= friction;
                self.rotor_rad_s = if rest { 0.0 } else { w1 };
                self.stuck = rest;
            } else {
                self.rotor_rad_s = w1;
            }
        }
        self.rotor_rad += self.rotor_rad_s * dt;
        t_gear
    }

    /// Spring torque on the joint at `theta` from the stops and the external load.
    fn spring_torque(&self, theta: f64, omega_g: f64, load: &JointLoad) -> (f64, f64) {
        let jp = &self.params.joint;
        let (lo, hi) = (jp.stop_min_deg.to_radians(), jp.stop_max_deg.to_radians());
        let mut t = load.torque_nm - load.stiffness_nm_per_rad * (theta - load.at_rad);
        let mut k = load.stiffness_nm_per_rad;
        if theta < lo {
            t += jp.stop_stiffness_nm_per_rad * (lo - theta)
                - jp.stop_damping_nm_s * omega_g.min(0.0);
            k += jp.stop_stiffness_nm_per_rad;
        } else if theta > hi {
            t -= jp.stop_stiffness_nm_per_rad * (theta - hi)
                + jp.stop_damping_nm_s * omega_g.max(0.0);
            k += jp.stop_stiffness_nm_per_rad;
        }
        (t, k)
    }

    /// Where the massless joint sits, and the gear torque on it.
    fn solve_joint(&self, theta_g: f64, omega_g: f64, load: &JointLoad) -> (f64, f64) {
        let half_gap = 0.5 * self.params.gear.backlash_deg.to_radians();
        let (lo_edge, hi_edge) = (theta_g - half_gap, theta_g + half_gap);
        let tf = self.params.joint.friction_nm;
        let old = self.joint_rad;
        // 1. Where springs and friction alone would leave it.
        let mut theta = old;
        for _ in 0..4 {
            let (s, k) = self.spring_torque(theta, omega_g, load);
            let target = if s > tf {
                tf
            } else if s < -tf {
                -tf
            } else {
                break;
            };
            if k <= 0.0 {
                // Unopposed push: it runs to the gear.
                theta = if s > 0.0 { hi_edge } else { lo_edge };
                break;
            }
            theta += (s - target) / k;
        }
        // 2. The gear's teeth bound it.
        if theta <= lo_edge {
            let (s, _) = self.spring_torque(lo_edge, omega_g, load);
            let pushed = lo_edge > old;
            let t = if pushed { -s + tf } else { -s - tf };
            (lo_edge, t.max(0.0))
        } else if theta >= hi_edge {
            let (s, _) = self.spring_torque(hi_edge, omega_g, load);
            let pushed = hi_edge < old;
            let t = if pushed { -s - tf } else { -s + tf };
            (hi_edge, t.min(0.0))
        } else {
            (theta, 0.0)
        }
    }
}
