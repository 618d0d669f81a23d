//! One control board: 21 MCUs running the firmware, their 42 axes, the shared sync line, the
//! shared CAN transceiver, the supply with its brown-outs, the power meter and the thermal
//! model.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tessera_firmware::hw::{BridgeMode, ResetCause, TickRate};
use tessera_protocol::NodeId;

use crate::error::TwinError;
use crate::manufacturing::AxisSpread;
use crate::mcu::{Mcu, RunState, TICK_US};
use crate::params::AxisParams;
use crate::power::{AxisPower, McuPower, PowerMeter, PowerParams, Thermal};
use crate::sensing::SensingParams;
use crate::supply::{Supply, SupplyLoad, SupplyParams};

/// Positioners on a board (paper).
pub const POSITIONERS: usize = 21;

/// Everything needed to build a board.
#[derive(Debug, Clone, PartialEq)]
pub struct BoardConfig {
    /// Nominal axis physics (alpha, beta): the datasheet part the board is built with, and
    /// what the firmware's factory configuration is written from.
    pub axes: [AxisParams; 2],
    /// How each robot's true part differs from [`Self::axes`] (default: not at all).
    pub spread: AxisSpread,
    /// Current-sense chain.
    pub sensing: SensingParams,
    /// Power model.
    pub power: PowerParams,
    /// Supply.
    pub supply: SupplyParams,
    /// Thermal model.
    pub thermal: Thermal,
    /// Write node ids into the firmware at power-up, as a finished discovery would have
    /// (default off: the nodes boot unassigned, as at first light, and the host's discovery
    /// finds them by UID and gives them their ids).
    pub preassign_ids: bool,
    /// Largest error of the firmware's initial alpha_hs0 estimate, electrical degrees: each
    /// rotor's true offset is drawn uniformly within +/- this of the firmware's 0 (paper:
    /// +/- 40 deg before datum).
    pub hs0_uncertainty_deg: f64,
    /// Body length of the factory application image, bytes (the bootloader verifies it at
    /// every boot; the twin runs the firmware as Rust, so a short body keeps a MUST plane's
    /// flash small). 0 = no image: the MCUs stay in the bootloader's update mode.
    pub factory_image_body: usize,
    /// What the MCUs' interrupts cost in CPU time (QEMU instruction counts; [`crate::cpu`]).
    pub cpu: crate::cpu::CpuCost,
    /// Let the axes use the validated cruise reduction in free constant-speed motion
    /// ([`crate::axis::cruise`]); off runs the full model on every tick.
    pub cruise: bool,
}

impl Default for BoardConfig {
    fn default() -> Self {
        Self {
            axes: [
                AxisParams::orbray(crate::params::JointParams::alpha()),
                AxisParams::orbray(crate::params::JointParams::beta()),
            ],
            spread: AxisSpread::none(),
            sensing: SensingParams::default(),
            power: PowerParams::default(),
            supply: SupplyParams::default(),
            thermal: Thermal::default(),
            preassign_ids: false,
            hs0_uncertainty_deg: 40.0,
            factory_image_body: 1024,
            cpu: crate::cpu::CpuCost::default(),
            cruise: true,
        }
    }
}

/// One board.
#[derive(Debug, Clone)]
pub struct Board {
    /// Module on the segment (0-11).
    pub module: u8,
    /// Board in the module (0-2).
    pub board: u8,
    /// The MCUs, positioner index order.
    pub mcus: Vec<Mcu>,
    /// The shared transceiver works.
    pub transceiver_ok: bool,
    /// Supply.
    pub supply: Supply,
    /// Power meter.
    pub power: PowerMeter,
    /// Thermal state.
    pub thermal: Thermal,
    /// Sync-line pulses seen.
    pub sync_pulses: u64,
    /// Bits this board's MCUs put on the bus since the last tick.
    pub tx_bits: u64,
    config: BoardConfig,
    power_up_at_us: Option<u64>,
    last_tick_us: u64,
    ticked_joints_deg: [[f64; 2]; POSITIONERS],
    tx_pending: bool,
}

impl Board {
    /// A powered-off board at (`module`, `board`) whose robots start at `joints_deg`; `seed`
    /// draws the rotor offsets, unique ids and sensing noise.
    pub fn new(
        config: BoardConfig,
        module: u8,
        board: u8,
        joints_deg: &[[f64; 2]],
        seed: u64,
    ) -> Result<Self, TwinError> {
        for a in &config.axes {
            a.validate()?;
        }
        if joints_deg.len() != POSITIONERS {
            return Err(TwinError::NoSuchPositioner {
                index: joints_deg.len(),
                count: POSITIONERS,
            });
        }
        let parts = config.spread.draw_board(&config.axes, POSITIONERS, seed)?;
        let factory = crate::mcu::factory_config(&config.axes);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut mcus = Vec::with_capacity(POSITIONERS);
        let image = (config.factory_image_body > 0)
            .then(|| crate::mcu::factory_image(config.factory_image_body));
        let uids = stm32_uids(POSITIONERS, seed);
        for ((j, part), uid) in joints_deg.iter().zip(parts).zip(uids) {
            // The 12 bytes the unique ids were once drawn from stay in the stream, so a seed's
            // rotor offsets and sensing noise are those of earlier runs.
            let mut stream_compat = [0u8; 12];
            rng.fill(&mut stream_compat);
            let u = config.hs0_uncertainty_deg.abs();
            let off = |r: &mut ChaCha8Rng| {
                if u > 0.0 {
                    r.random_range(-u..=u).to_radians()
                } else {
                    0.0
                }
            };
            let offsets = [off(&mut rng), off(&mut rng)];
            let hw = crate::mcu::McuParts {
                axes: part,
                sensing: config.sensing,
                factory,
                cpu: config.cpu,
            };
            let mut m = Mcu::new(uid, hw, *j, offsets, rng.random());
            for a in &mut m.axes {
                a.cruise = config.cruise;
            }
            if let Some(img) = &image {
                m.factory_install(img)
                    .map_err(|e| TwinError::Protocol(format!("factory image: {e}")))?;
            }
            mcus.push(m);
        }
        let mut ticked_joints_deg = [[0.0; 2]; POSITIONERS];
        for (t, m) in ticked_joints_deg.iter_mut().zip(&mcus) {
            *t = m.joints_deg();
        }
        Ok(Self {
            ticked_joints_deg,
            tx_pending: true,
            module,
            board,
            mcus,
            transceiver_ok: true,
            supply: Supply::new(config.supply),
            power: PowerMeter::default(),
            thermal: config.thermal,
            sync_pulses: 0,
            tx_bits: 0,
            config,
            power_up_at_us: None,
            last_tick_us: 0,
        })
    }

    /// The board's configuration.
    pub fn config(&self) -> &BoardConfig {
        &self.config
    }

    /// Powers the board at `now_us`: every MCU boots (flash as it was left).
    pub fn power_on(&mut self, now_us: u64) {
        self.last_tick_us = now_us;
        for (i, m) in self.mcus.iter_mut().enumerate() {
            m.reset(ResetCause::PowerOn, now_us);
            if self.config.preassign_ids
                && m.fw.node.id.is_none()
                && let Ok(id) = NodeId::new(self.module, self.board, i as u8)
            {
                m.assign_id(id);
            }
        }
        self.note_tx();
    }

    /// Breaks or repairs the shared CAN transceiver (all 21 MCUs lose the bus).
    pub fn set_transceiver_ok(&mut self, ok: bool) {
        self.transceiver_ok = ok;
    }

    /// The sync line falls at `now_us`: every MCU sees the edge at the same instant.
    pub fn sync_pulse(&mut self, now_us: u64) {
        self.sync_pulses += 1;
        for m in &mut self.mcus {
            m.sync_edge(now_us);
        }
        self.note_tx();
    }

    /// Replaces the 12 V input profile (see [`Supply::set_profile`]).
    pub fn set_supply_profile(&mut self, points: Vec<(u64, f64)>) {
        self.supply.set_profile(points);
    }

    /// Robot `i`.
    pub fn mcu(&self, i: usize) -> Result<&Mcu, TwinError> {
        self.mcus.get(i).ok_or(TwinError::NoSuchPositioner {
            index: i,
            count: POSITIONERS,
        })
    }

    /// Robot `i`, mutable.
    pub fn mcu_mut(&mut self, i: usize) -> Result<&mut Mcu, TwinError> {
        self.mcus.get_mut(i).ok_or(TwinError::NoSuchPositioner {
            index: i,
            count: POSITIONERS,
        })
    }

    /// The tick at `now_us`: supply events of the interval, then every MCU's physics and tick,
    /// then power and temperature.
    pub fn tick(&mut self, now_us: u64) {
        let t0 = self.last_tick_us.min(now_us);
        self.last_tick_us = now_us;
        let load = SupplyLoad {
            running_w: self.power.last.input_w,
            after_pvd_w: self.braked_load_w(),
        };
        let ev = self.supply.step(t0, now_us, load);
        if let Some(t) = ev.pvd_at_us {
            for m in &mut self.mcus {
                m.brownout(t);
            }
        }
        if let Some(t) = ev.power_down_at_us {
            for m in &mut self.mcus {
                m.power_off(t);
            }
        }
        if let Some(t) = ev.power_up_at_us {
            self.power_up_at_us = Some(t);
        }
        if let Some(t) = self.power_up_at_us
            && t <= now_us
            && self.supply.vdd() >= self.supply.params.por_v
        {
            self.power_up_at_us = None;
            self.power_on(t);
        }
        let vdd_mv = (self.supply.vdd() * 1000.0).round() as u16;
        let rail = self.supply.motor_rail_for(self.supply.bulk_v());
        let driver_c = self.thermal.driver_c(0.0);
        for m in &mut self.mcus {
            m.hw.vdd_mv = vdd_mv;
            m.hw.driver_temp_decic = (driver_c * 10.0).round() as i16;
            m.hw.mcu_temp_decic = (self.thermal.board_c * 10.0).round() as i16;
            for a in &mut m.axes {
                a.set_rail_v(rail);
            }
            m.tick(now_us);
        }
        for (t, m) in self.ticked_joints_deg.iter_mut().zip(&self.mcus) {
            *t = m.joints_deg();
        }
        self.note_tx();
        self.account_power(rail);
    }

    /// Records whether any MCU has a frame waiting to transmit (taken while the MCUs are in
    /// cache, so the segment's arbitration need not visit the boards without one).
    pub(crate) fn note_tx(&mut self) {
        self.tx_pending = self
            .mcus
            .iter()
            .any(|m| !m.hw.tx.is_empty() && m.run != RunState::Off);
    }

    /// Marks the board as possibly having frames to send (after a frame was handed to it).
    pub(crate) fn mark_tx(&mut self) {
        self.tx_pending = true;
    }

    /// False when, as of the last tick, sync edge, power-on or frame handed to it, none of the
    /// board's MCUs has a frame waiting (only meaningful within a segment's advance window:
    /// the MCUs are public and may be changed between windows).
    pub(crate) fn may_have_tx(&self) -> bool {
        self.tx_pending
    }

    /// True joint angles of every robot as the last [`Self::tick`] left them, degrees (a
    /// compact copy taken while the MCUs were in cache, for the plane's contact model).
    pub fn ticked_joints_deg(&self) -> &[[f64; 2]; POSITIONERS] {
        &self.ticked_joints_deg
    }

    /// Input power with every axis braked and the MCUs busy (the brown-out save).
    fn braked_load_w(&self) -> f64 {
        let p = &self.config.power;
        let powered = self.mcus.iter().filter(|m| m.run != RunState::Off).count() as f64;
        let v33 = powered * 3.3 * (p.mcu_run_a + 2.0 * p.ina_a) / p.efficiency[2];
        let v5 = if powered > 0.0 {
            5.0 * (p.can_recessive_a + p.spi_flash_a) / p.efficiency[1]
        } else {
            0.0
        };
        v33 + v5
    }

    fn account_power(&mut self, rail_v: f64) {
        let p = &self.config.power;
        let mut mcus = [McuPower::Off; POSITIONERS];
        let mut axes = [AxisPower::default(); 2 * POSITIONERS];
        for (i, m) in self.mcus.iter().enumerate() {
            let powered = m.run != RunState::Off;
            mcus[i] = if !powered {
                McuPower::Off
            } else {
                match m.hw.tick_rate {
                    TickRate::Normal => McuPower::Ticking {
                        moving: m.fw.axes.iter().any(|a| a.is_moving()),
                    },
                    TickRate::Slowed(n) => McuPower::Slowed { divider: n },
                    TickRate::Stopped => McuPower::Stopped,
                }
            };
            for k in 0..2 {
                let o = &m.last_output[k].integrals;
                let r = m.axes[k].params.circuit_resistance_ohm();
                let bridge = if powered && rail_v > 4.5 {
                    Some(m.hw.bridge[k])
                } else {
                    None
                };
                let live = bridge.is_some() && bridge != Some(BridgeMode::Off);
                axes[2 * i + k] = AxisPower {
                    bridge,
                    dc_link_a: if live { o.mean_dc_link_a } else { 0.0 },
                    copper_w: if live { r * o.mean_sum_sq_a2 } else { 0.0 },
                    abs_sum_a: if live { o.mean_abs_sum_a } else { 0.0 },
                };
            }
        }
        let dominant = 0.5 * (self.tx_bits as f64 * 1e-6 / (TICK_US as f64 * 1e-6)).min(1.0);
        self.tx_bits = 0;
        let d = &self.config.axes[0].drive;
        let bp = p.board(
            &mcus,
            &axes,
            dominant,
            rail_v.max(0.0),
            d.switch_edge_s,
            d.pwm_hz,
        );
        let dt = TICK_US as f64 * 1e-6;
        self.power.add(&bp, dt);
        // Heat on the board: everything but the winding copper and the mechanical work (the
        // motors sit in the positioners, not on the board).
        self.thermal.step((bp.input_w - bp.copper_w).max(0.0), dt);
    }

    /// True joint angles of every robot, degrees.
    pub fn joints_deg(&self) -> Vec<[f64; 2]> {
        self.mcus.iter().map(Mcu::joints_deg).collect()
    }

    /// Forces every MCU's control loop to stall (injected fault): the watchdog resets them.
    pub fn hang(&mut self, positioner: usize) -> Result<(), TwinError> {
        self.mcu_mut(positioner)?.hang();
        Ok(())
    }
}

/// The 96-bit unique ids of the `n` MCUs of one board, laid out as the STM32G4's (RM0440,
/// 48.1 "Unique device ID register"): bits 31:0 the X and Y coordinates of the die on its wafer
/// (BCD, 16 bits each), bits 39:32 the wafer number, bits 95:40 the lot number (7 ASCII
/// characters). ASSUMPTION: the 21 MCUs of a board come off one reel, so they share lot and
/// wafer and differ only in their die coordinates (drawn distinct, up to 99 per axis); boards
/// draw their own lot. Nothing in a UID says where the MCU is mounted.
pub fn stm32_uids(n: usize, seed: u64) -> Vec<[u8; 12]> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5354_4D33_3255_4944);
    const LOT_CHARS: &[u8] = b"0123456789ABCDEFGHIJKLMNOPQRSTUVWXYZ";
    let mut lot = [0u8; 7];
    for c in &mut lot {
        *c = LOT_CHARS[rng.random_range(0..LOT_CHARS.len())];
    }
    let wafer: u8 = rng.random_range(1..=25);
    let bcd = |v: u16| ((v / 10) << 4) | (v % 10);
    let mut coords: Vec<(u16, u16)> = Vec::with_capacity(n);
    while coords.len() < n {
        let c = (rng.random_range(1..=99), rng.random_range(1..=99));
        if !coords.contains(&c) {
            coords.push(c);
        }
    }
    coords
        .into_iter()
        .map(|(x, y)| {
            let xy = (u32::from(bcd(x)) << 16) | u32::from(bcd(y));
            let mut uid = [0u8; 12];
            uid[..4].copy_from_slice(&xy.to_le_bytes());
            uid[4] = wafer;
            uid[5..].copy_from_slice(&lot);
            uid
        })
        .collect()
}
