//! The hardware traits: everything the positioner logic asks of one MCU and its board.
//!
//! The logic never touches a register. A board-support crate (`board-g4`) implements these
//! traits on STM32G4 peripherals; the digital twin implements them on its physics; the host
//! tests implement them on [`crate::mock::MockHardware`]. Each trait states its contract (what
//! the logic relies on) in the style of moteus' `MotorDriver`, but written down.
//!
//! # Timing contract shared by every implementation
//!
//! ```text
//!  PWM (per axis, centre-aligned, 20 kHz = 50 us period, counter 0 -> ARR -> 0)
//!
//!  counter  0 ........... ARR ........... 0        phase x is HIGH while counter < duty_x * ARR
//!  vector  111 |two| one |000| one |two| 111       (top switch on = HIGH)
//!               [sig burst]^ref                    current pair, LAST period before the tick
//!
//!  tick (2 kHz = 500 us = 10 PWM periods): the tick interrupt runs right after the counter
//!  underflow that ends period 10; duties written during the tick take effect at the next
//!  underflow (preload), i.e. within one PWM period.
//! ```
//!
//! * **Phase voltage.** Duty `d` (a [`Duty`], 0..=1 as `u16` / 65535) of phase x means that
//!   the phase's half-bridge connects it to the motor rail (`Vm` = 6 V on the board, DESIGN.md)
//!   for the fraction `d` of every 50 us period, and to ground for the rest. The period-average
//!   phase-to-ground voltage is `d * Vm`. Centre-aligned: the HIGH interval of every phase is
//!   centred on the counter underflow (the period boundary), so in one period the bridge visits
//!   111 -> (two high) -> (one high) -> 000 at the counter peak -> back again.
//! * **DC-link current sampling.** Each axis has one shunt in the low-side return of its
//!   bridge; the INA gains it, and an **RC low-pass at the INA output** (ASSUMPTION 1.5 kOhm +
//!   100 nF at the ADC pin, tau = 150 us, three PWM periods) makes the ADC read the **mean**
//!   DC-link current, `P_in / Vm`, not the pulse train. (Why: with the 4 mm motors' 6.4 us
//!   electrical time constant against the 25 us half period, the unfiltered current mid active
//!   vector is ripple, 160-235 mA at a 150 mA amplitude, and hides the stall; the first version
//!   of this contract sampled it there. BENCHMARKS.md, "Digital twin".) Per axis and per tick
//!   the board delivers one pair, taken in the last PWM period before the tick:
//!   - the **signal**: the filtered INA output, converted `n` times back to back (STM32G4
//!     injected oversampling, `n` = 16 on the board) in a burst that ends just before the
//!     counter peak; the logic asks for the peak ([`PhaseDuties::signal_at`] =
//!     [`crate::foc::SIGNAL_AT_PEAK`]) and the board clamps the burst's start so that it ends in
//!     time. Next to the peak the filter's residual ripple is smallest and the same at every
//!     electrical angle (a constant +1.2 mA in the twin's brute-force check);
//!   - the **reference**: the INA's REF net on a second ADC input, converted the same way at
//!     the counter peak.
//!
//!   Both are delivered as sums with `pairs` = `n`. The logic ([`crate::detect`]) subtracts the
//!   reference: the REF divider's drift with the 3.3 V rail, the ADC offset and pick-up common to
//!   the two side-by-side inputs cancel; the INA's own input offset (+/-150 uV, 1.5 mA) remains
//!   and is irrelevant to the detectors, which look at excursions from a running baseline
//!   (`NodeConfig::current_offset_codes` can take it out for telemetry). The oversampling
//!   averages the ADC's conversion noise: 0.15 mA rms per tick at 0.4 mA per code.
//! * **Brake** = all three low-side switches on (windings shorted, no current in the shunt):
//!   the rotor is stopped by its own back-EMF; there is no holding torque (the 4 mm motors are
//!   ironless, so there is no cogging either). **Outputs off** = all six switches off (high
//!   impedance, DRV8316 in sleep or Hi-Z): the rotor is free; the gear's friction holds the arm.
//!   **Hold** is not a hardware mode: it is the last voltage vector kept on the phases (paper,
//!   "Application firmware": the voltages are held at their last value for rotor lock).

use tessera_protocol::Frame;

/// One of the positioner's two joints.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Axis {
    /// The first (theta) joint.
    Alpha = 0,
    /// The second (phi) joint.
    Beta = 1,
}

impl Axis {
    /// Both axes, alpha first.
    pub const BOTH: [Axis; 2] = [Axis::Alpha, Axis::Beta];

    /// 0 for alpha, 1 for beta.
    pub const fn index(self) -> usize {
        self as usize
    }
}

/// A PWM duty cycle: `0` keeps the phase low for the whole period, `u16::MAX` high.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct Duty(pub u16);

impl Duty {
    /// The duty as a fraction 0..=1.
    pub fn fraction(self) -> f32 {
        f32::from(self.0) / f32::from(u16::MAX)
    }

    /// Compare value for a timer whose counter runs 0..=`arr` (rounded down).
    pub fn compare_value(self, arr: u16) -> u16 {
        ((u32::from(self.0) * u32::from(arr)) / u32::from(u16::MAX)) as u16
    }
}

/// Three phase duties and the signal-sample instant for one axis and one PWM period.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PhaseDuties {
    /// Duties of phases A, B, C.
    pub duty: [Duty; 3],
    /// Where the CDS signal sample is taken: fraction of the up-counting half period
    /// (`u16::MAX` = the counter peak). See the module docs.
    pub signal_at: Duty,
}

/// What the bridge of an axis does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum BridgeMode {
    /// PWM with the last duties written (the voltage vector is applied).
    #[default]
    Driving,
    /// All low sides on: windings shorted.
    Brake,
    /// All switches off: high impedance.
    Off,
}

/// Three-phase PWM of both axes (on the STM32G4: TIM1 for alpha, TIM8 for beta, centre-aligned
/// mode 1, preload on, 20 kHz, dead time set by the DRV8316).
///
/// Contract:
/// - Calls never block and never fail; they take effect at the next PWM period boundary.
/// - `set_duties` also leaves `brake`/`outputs_off`: after it the bridge drives again.
/// - `brake` and `outputs_off` are idempotent and must work even if the timer is stopped.
/// - After reset, before the logic's first call, both bridges are braked (DRV8316 brake input
///   asserted or low sides forced), never driving.
pub trait PhasePwm {
    /// Apply `duties` to `axis` from the next PWM period on.
    fn set_duties(&mut self, axis: Axis, duties: PhaseDuties);
    /// Short the windings of `axis` (all low sides on).
    fn brake(&mut self, axis: Axis);
    /// Switch every transistor of `axis` off (high impedance).
    fn outputs_off(&mut self, axis: Axis);
}

/// One measurement of an axis's mean DC-link current: the signal/reference pair of the module
/// docs (the paper's "correlated double sampling"), as sums over `pairs` conversions each.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CdsSample {
    /// Sum of the signal-sample ADC codes (12-bit codes, right aligned).
    pub signal_sum: u32,
    /// Sum of the reference-sample ADC codes.
    pub reference_sum: u32,
    /// Number of pairs summed (0 = no conversion completed: the logic keeps its last value).
    pub pairs: u16,
}

/// The ADC of the DC-link currents (on the STM32G4: two injected ranks of ADC1/ADC2, the
/// filtered INA output and the INA REF net, each oversampled x16, triggered by TIM1/TIM8
/// channel 4 for the signal and channel 6 at the counter peak for the reference).
///
/// Contract:
/// - `dc_link` returns the pair taken since the previous call, following the timing of the
///   module docs, as sums over `pairs` conversions; it never blocks. Codes grow with current
///   flowing from the rail into the bridge; zero current reads at the INA reference (about
///   mid-scale), which the subtraction of the reference sum removes.
/// - The signal input is low-pass filtered on the board (RC, tau ~150 us): the value is the
///   mean DC-link current of the last few PWM periods, not an instantaneous one.
pub trait CurrentAdc {
    /// The CDS pair(s) of `axis` acquired during the tick that just ended.
    fn dc_link(&mut self, axis: Axis) -> CdsSample;
}

/// Why a frame could not be queued.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CanTxError {
    /// Every transmit buffer is full; the frame was not queued.
    QueueFull,
}

/// The CAN transmitter (on the STM32G4: FDCAN1 in classic mode, 1 Mbit/s, 3-element TX FIFO).
///
/// Contract: `transmit` queues the frame for arbitration and returns at once; the hardware
/// sends queued frames in identifier-priority order. It is called from the CAN-receive and
/// tick contexts, never concurrently (see [`crate::Positioner`]).
pub trait CanTx {
    /// Queue `frame` for transmission.
    fn transmit(&mut self, frame: &Frame) -> Result<(), CanTxError>;
}

/// Supply and temperature monitors (on the STM32G4: ADC channels VREFINT and TS, PVD).
///
/// Contract: readings are the latest conversions, taken in the background; reading never
/// blocks. The supply monitor's interrupt calls [`crate::Positioner::on_brownout`]. Two
/// designs: the paper's, the PVD on Vdd at 2.9 V (PVDLS level 6, RM0440), and the recommended
/// power-fail warning from the 12 V input (a divider into PVD_IN, PVDLS level 7, firing at
/// ~9 V on the input bulk): the twin shows the paper's tears the save with 21 MCUs on the
/// rail (~130 us from 2.9 V to the 1.7 V reset against 4 x 82 us of programming), the warning
/// from the input leaves ~1.5 ms (BENCHMARKS.md, "Validation").
pub trait Monitors {
    /// MCU supply voltage in millivolts.
    fn vdd_mv(&mut self) -> u16;
    /// Temperature of the motor driver (DRV8316 die or a sensor beside it), in 0.1 degC:
    /// the one the over-temperature limit applies to.
    fn driver_temperature_decic(&mut self) -> i16;
    /// MCU die temperature (STM32G4 TS channel), in 0.1 degC.
    fn mcu_temperature_decic(&mut self) -> i16;
}

/// The independent watchdog (on the STM32G4: IWDG, LSI clock).
///
/// Contract: `feed` reloads it. The timeout must exceed the longest flash stall
/// ([`crate::layout::PAGE_ERASE_MAX_US`] plus one tick) and be short enough to catch a stalled
/// loop: 50 ms suggested.
pub trait Watchdog {
    /// Reload the watchdog counter.
    fn feed(&mut self);
}

/// Why the MCU last came out of reset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum ResetCause {
    /// Power-on or brown-out reset.
    #[default]
    PowerOn,
    /// The independent watchdog expired: the control loop had stalled.
    Watchdog,
    /// A software reset (for example after an update or `reboot_to_bootloader`).
    Software,
    /// The reset pin.
    Pin,
}

/// The tick timer and a free-running microsecond clock.
///
/// Contract: `now_us` counts microseconds from the crystal (so that the 21 MCUs of a board,
/// started together by the sync edge, stay together: 20 ppm is 0.8 ms over a 40 s move) and
/// wraps at 2^32. `set_tick_rate` changes how often `on_tick` is called from the next period.
pub trait Clock {
    /// Microseconds since an arbitrary origin (wrapping).
    fn now_us(&self) -> u32;
    /// Ask for `on_tick` calls at `rate`.
    fn set_tick_rate(&mut self, rate: TickRate);
}

/// How often the control tick runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum TickRate {
    /// 2 kHz (paper, "Application firmware").
    #[default]
    Normal,
    /// One tick every `n` normal periods (low-power hold with periodic supervision).
    Slowed(u16),
    /// No ticks; the MCU wakes only on CAN receive, the sync edge or the supply monitor.
    Stopped,
}

/// Identity, reset cause and reboot.
///
/// Contract: `request_bootloader` must not reset at once: the board lets the transmit queue
/// drain (so the acknowledgement reaches the host), then leaves the bootloader's boot request
/// (in the persistent boot-state words the bootloader reads) and resets.
pub trait System {
    /// The MCU's 96-bit unique id (on the STM32G4 at 0x1FFF_7590, RM0440 48.1).
    fn unique_id(&self) -> [u8; 12];
    /// Hardware id matched against firmware images.
    fn hardware_id(&self) -> u16;
    /// Why the MCU last came out of reset.
    fn reset_cause(&self) -> ResetCause;
    /// Reboot into the bootloader once pending frames are sent.
    fn request_bootloader(&mut self);
}

/// The whole MCU as the application sees it.
pub trait Hardware:
    PhasePwm + CurrentAdc + CanTx + Monitors + Watchdog + Clock + System + crate::flash::Flash
{
}

impl<T> Hardware for T where
    T: PhasePwm + CurrentAdc + CanTx + Monitors + Watchdog + Clock + System + crate::flash::Flash
{
}
