//! A simulated focal plane at the protocol level: one bit-timed virtual CAN segment per
//! segment of a layout, each carrying [`VirtualPositioner`]s (the simulated Fiber View Camera,
//! `crate::reconfig::FvcModel`, images the fibres where they really are).
//!
//! **This does not run the firmware.** The virtual positioners answer every command as the
//! firmware does, move along ideal trapezoids with a modelled datum error and backlash, and
//! exist for fast scale experiments (`--bus sim`: a MUST reconfiguration in seconds) and
//! protocol-level fault injection. The default everywhere is the digital twin
//! ([`crate::twin`]), where every MCU runs the real firmware on motor and bus physics.
//!
//! # The bus
//!
//! Virtual time in nanoseconds. Whenever the bus is idle, every frame waiting to be sent (the
//! host's queue head and every node's pending replies) takes part in arbitration and the lowest
//! identifier wins (ISO 11898-1); identical frames sent at once by several nodes (the UID
//! search answers) merge into one. A frame occupies the bus for its exact stuffed length plus
//! interframe space (`tessera_protocol::timing`). Faults, each seeded:
//! * `error_rate`: a frame is destroyed by a bus error, costs its time plus an error frame,
//!   and is retransmitted automatically (what CAN does with corrupted frames);
//! * `rx_drop_rate`: one receiver misses a frame that the others got (a receive FIFO overrun),
//!   the harsher case for a broadcast update.
//!
//! A node queues its answer `reply_latency_s` after a request ends (paper: answers are sent at
//! once from the CAN receive interrupt).
//!
//! # The truth
//!
//! The segment knows each robot's true calibration (the layout's nominal one perturbed with
//! [`ErrorSources::calibration`]), each axis's datum error and backlash, so the camera can
//! render where the fibres really are while the host only knows its own model.
//!
//! Both this and the twin sit behind [`crate::Transport`].

pub mod boot;
pub mod motion;
pub mod node;
mod playback;
mod segment;

use std::collections::HashMap;
use std::sync::{Arc, Mutex, MutexGuard};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tessera_geometry::{CalibrationSpread, JointAngles, Layout};
use tessera_protocol::{FirmwareVersion, NodeId, Program};

pub use node::VirtualPositioner;
pub use segment::{SimSegment, SimTransport};

use motion::{AxisMotion, Backlash};
use node::{SLOTS, SimAxis};

/// Error sources of the simulated hardware. Defaults from PARAMETERS.md where it has them.
#[derive(Debug, Clone, PartialEq)]
pub struct ErrorSources {
    /// True calibration minus the host's nominal model (arm lengths, centres, zero angles).
    /// Default: `tessera_geometry::CalibrationSpread::default()` (20 um centres, 10 um arms,
    /// 0.5 deg zeros; the order of the paper's 5-13 um uncalibrated errors).
    pub calibration: CalibrationSpread,
    /// Uncertainty of the datum's rotor angle alpha_hs0, electrical degrees, uniform +/-
    /// (paper: +/- 40 deg electrical).
    pub datum_error_elec_deg: f64,
    /// Motor pole pairs (electrical to mechanical). ASSUMPTION: 1, as the 4 mm Maxon EC 4
    /// class motors have.
    pub pole_pairs: f64,
    /// Gear ratio (paper: 280:1 Maxon or 337:1 Orbray).
    pub gear_ratio: f64,
    /// Gear play at the joint, deg. ASSUMPTION: 0.05 deg (1.6 um at the fibre on a 1.8 mm
    /// arm); the paper names backlash as a dominant residual without a figure.
    pub backlash_deg: f64,
}

impl Default for ErrorSources {
    fn default() -> Self {
        Self {
            calibration: CalibrationSpread::default(),
            datum_error_elec_deg: 40.0,
            pole_pairs: 1.0,
            gear_ratio: 337.0,
            backlash_deg: 0.05,
        }
    }
}

/// Configuration of a simulated focal plane.
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    /// Bit rate (paper: 1 Mbit/s).
    pub bitrate: u32,
    /// Fraction of frames destroyed by a bus error and retransmitted.
    pub error_rate: f64,
    /// Fraction of (frame, receiver) pairs lost at one receiver.
    pub rx_drop_rate: f64,
    /// Time from the end of a request to the node's answer being queued, s. ASSUMPTION: 50 us
    /// (CAN receive interrupt, decode, enqueue on a 170 MHz STM32G4).
    pub reply_latency_s: f64,
    /// Error sources of the hardware.
    pub errors: ErrorSources,
    /// Seed of every random choice (calibration truth, datum errors, UIDs, bus faults).
    pub seed: u64,
    /// Nodes already have their ids and a datum (a commissioned focal plane). `false`: a
    /// first boot, every node unassigned and without datum.
    pub commissioned: bool,
    /// Go-to speed, deg/s (planner's default limit: 180 deg/s at the joint).
    pub speed_deg_s: f64,
    /// Go-to acceleration, deg/s^2 (planner default: 1,800).
    pub accel_deg_s2: f64,
    /// Starting joint angles, one per robot; `None`: every robot folded (alpha 180, beta 180).
    pub initial: Option<Vec<JointAngles>>,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            bitrate: tessera_protocol::timing::BITRATE,
            error_rate: 0.0,
            rx_drop_rate: 0.0,
            reply_latency_s: 50e-6,
            errors: ErrorSources::default(),
            seed: 1,
            commissioned: true,
            speed_deg_s: 180.0,
            accel_deg_s2: 1800.0,
            initial: None,
        }
    }
}

/// A simulated focal plane: its segments and the truth the camera sees.
pub struct SimFocalPlane {
    /// Segments, index = segment number.
    pub segments: Vec<Arc<Mutex<SimSegment>>>,
    /// The layout with the robots' *true* calibrations.
    pub truth: Layout,
}

fn uid_for(rng: &mut ChaCha8Rng) -> [u8; 12] {
    let mut uid = [0u8; 12];
    rng.fill(&mut uid[..]);
    uid
}

impl SimFocalPlane {
    /// Builds one segment per layout segment. `layout` is the host's nominal model; the truth
    /// is drawn from it with `cfg.errors`.
    pub fn new(layout: &Layout, cfg: &SimConfig) -> Self {
        let mut truth = layout.clone();
        truth.perturb_calibration(cfg.seed ^ 0xCA11_B8A7, &cfg.errors.calibration);
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        let n_seg = layout.segment_count().max(1);
        let mut per_segment: Vec<Vec<(usize, VirtualPositioner)>> = vec![Vec::new(); n_seg];
        let datum_deg = cfg.errors.datum_error_elec_deg
            / cfg.errors.pole_pairs.max(1e-9)
            / cfg.errors.gear_ratio.max(1e-9);
        let ranges = layout.instrument.joint_ranges;
        for r in &layout.robots {
            let Some(addr) = r.node else { continue };
            let start = cfg
                .initial
                .as_ref()
                .and_then(|v| v.get(r.index).copied())
                .unwrap_or(JointAngles::new(180.0, ranges.beta_max_deg));
            let axis = |angle: f64, range: (f64, f64), rng: &mut ChaCha8Rng| SimAxis {
                motion: AxisMotion::Still(angle),
                backlash: Backlash {
                    play_deg: cfg.errors.backlash_deg,
                    side: if rng.random::<bool>() { 1.0 } else { -1.0 },
                },
                datum_offset_deg: rng.random_range(-1.0..=1.0) * datum_deg,
                datumed: cfg.commissioned,
                collision: false,
                braked: false,
                speed_deg_s: cfg.speed_deg_s,
                accel_deg_s2: cfg.accel_deg_s2,
                range_deg: range,
            };
            let a = axis(
                start.alpha_deg,
                (ranges.alpha_min_deg, ranges.alpha_max_deg),
                &mut rng,
            );
            let b = axis(
                start.beta_deg,
                (ranges.beta_min_deg, ranges.beta_max_deg),
                &mut rng,
            );
            let node = NodeId::new(addr.module_in_segment, addr.board, addr.positioner).ok();
            let vp = VirtualPositioner {
                uid: uid_for(&mut rng),
                hardware_id: boot::HARDWARE_ID,
                node: if cfg.commissioned { node } else { None },
                program: Program::Application,
                app_version: FirmwareVersion::new(1, 0, 0),
                app_valid: true,
                axes: [a, b],
                slots: vec![None; SLOTS],
                assembler: Default::default(),
                selected_slot: 0,
                armed: None,
                low_power: false,
                config_unsaved: false,
                config: Default::default(),
                last_fault: 0,
                uid_confirmed: 0,
                selected: false,
                update: Default::default(),
                reboot_at: None,
                mute: false,
                collision_after_s: None,
                collision_at: None,
                datum_speed_deg_s: 30.0,
                temperature_c: 25,
            };
            if let Some(v) = per_segment.get_mut(usize::from(addr.segment)) {
                v.push((r.index, vp));
            }
        }
        let segments = per_segment
            .into_iter()
            .enumerate()
            .map(|(i, nodes)| {
                let seed = cfg
                    .seed
                    .wrapping_add(0x9E37_79B9_7F4A_7C15u64.wrapping_mul(i as u64 + 1));
                Arc::new(Mutex::new(SimSegment::new(i, nodes, &truth, cfg, seed)))
            })
            .collect();
        Self { segments, truth }
    }

    /// A transport for each segment, in segment order.
    pub fn transports(&self) -> Vec<SimTransport> {
        self.segments
            .iter()
            .map(|s| SimTransport::new(Arc::clone(s)))
            .collect()
    }

    /// Locks segment `i`.
    pub fn segment(&self, i: usize) -> Option<MutexGuard<'_, SimSegment>> {
        self.segments
            .get(i)
            .map(|s| s.lock().unwrap_or_else(|e| e.into_inner()))
    }

    /// The board-test record of every segment: UID -> the node id of the robot's place in the
    /// layout (the commissioning map a factory writes when it tests the boards), for
    /// first-boot discovery.
    pub fn board_test_record(&self) -> Vec<HashMap<[u8; 12], NodeId>> {
        self.segments
            .iter()
            .map(|s| {
                let s = s.lock().unwrap_or_else(|e| e.into_inner());
                s.robots()
                    .iter()
                    .zip(&s.nodes)
                    .filter_map(|(&r, vp)| {
                        let a = self.truth.robots.get(r)?.node?;
                        let id = NodeId::new(a.module_in_segment, a.board, a.positioner).ok()?;
                        Some((vp.uid, id))
                    })
                    .collect()
            })
            .collect()
    }

    /// True fibre positions of every robot of the layout, mm (`None` for robots that are not
    /// on any simulated segment), each at its segment's current time.
    pub fn true_fibres(&self) -> Vec<Option<[f64; 2]>> {
        let mut out = vec![None; self.truth.robots.len()];
        for s in &self.segments {
            let s = s.lock().unwrap_or_else(|e| e.into_inner());
            for (robot, p) in s.true_fibres() {
                if let Some(o) = out.get_mut(robot) {
                    *o = Some(p);
                }
            }
        }
        out
    }

    /// Finds the segment and node index of robot `robot` and applies `f` to the node.
    pub fn with_robot<R>(
        &self,
        robot: usize,
        f: impl FnOnce(&mut VirtualPositioner) -> R,
    ) -> Option<R> {
        for s in &self.segments {
            let mut s = s.lock().unwrap_or_else(|e| e.into_inner());
            if let Some(n) = s.node_of_robot(robot) {
                return Some(f(n));
            }
        }
        None
    }
}
