//! Tessera digital twin: the hardware of a Tessera focal plane in software, running the
//! unmodified `tessera-firmware` in every simulated MCU, in virtual time.
//!
//! | layer | module | model |
//! |---|---|---|
//! | phase circuit | [`electrical`] | exact exponential solution of the RL + back-EMF circuit over each PWM interval |
//! | axis | [`axis`] | rotor, gear (ratio, backlash, load-dependent loss), massless joint with hard stops and external torque; exact steady-hold path, validated cruise reduction |
//! | parameters | [`params`] | named sets (`orbray`, `maxon`) with their sources |
//! | parts | [`manufacturing`] | each robot's own part drawn from documented tolerances around the preset (adversarial world) |
//! | current sense | [`sensing`] | shunt, INA (gain/offset/noise), RC anti-alias filter (the mean DC-link current), REF-net reference, 12-bit ADC with x16 oversampling |
//! | flash | [`flash`] | sparse 128 KB STM32G431 flash with timing and power-cut tearing |
//! | MCU | [`mcu`], [`cpu`] | the firmware's hardware traits on the above; watchdog; CAN mailboxes; CPU time of the tick and receive interrupts from QEMU instruction counts |
//! | board | [`board`] | 21 MCUs, sync line, shared transceiver, supply, power, thermal |
//! | supply | [`supply`] | 12 V input profile, bulk hold-up, rails, PVD / reset thresholds |
//! | power | [`power`] | rail loads from datasheets, MCU duty cycle from instruction counts, thermal RC |
//! | bus | [`can`], [`segment`], [`confinement`] | bit-timed CAN segment: arbitration, identical frames merged, ACK, error frames, ISO 11898-1 error counters, error-passive, bus-off |
//! | camera | [`camera`] | the true FVC (lens, spots, fiducials, chip, von Karman air) the metrology does not know: the adversarial world |
//! | plane | [`plane`] | segments of a geometry layout advanced together; neighbour contacts |
//! | truth | [`oracle`] | the one read-only door to the ground truth (reports, plots, camera renderer, tests) |
//! | scenarios | [`scenario`] | datum traces, power budgets and the validation scenarios |
//! | speed | [`bench`] | every robot moving: positioner-ticks per wall- and CPU-second |
//!
//! # Determinism
//!
//! Time is virtual (ns on the bus, us in the MCUs); every random draw (part spread, noise,
//! rotor offsets, faults) comes from a ChaCha8 stream seeded from the caller's seed and the
//! element's position, so a run is bit-for-bit repeatable, with or without rayon's threads
//! (each board and segment owns its own streams; the parallel phases never share state).

pub mod axis;
pub mod bench;
pub mod board;
pub mod camera;
pub mod can;
pub mod confinement;
pub mod cpu;
pub mod electrical;
pub mod error;
pub mod flash;
pub mod manufacturing;
pub mod mcu;
pub mod oracle;
pub mod params;
pub mod plane;
pub mod power;
pub mod scenario;
pub mod segment;
pub mod sensing;
pub mod supply;

pub use axis::{AxisModel, JointLoad, TickOutput};
pub use board::{Board, BoardConfig};
pub use can::{BusStats, FaultInjection};
pub use cpu::{CpuCost, CpuStats};
pub use electrical::{BridgeDrive, PwmPeriod};
pub use error::TwinError;
pub use manufacturing::{AxisSpread, Tolerance, World};
pub use mcu::Mcu;
pub use oracle::Oracle;
pub use params::{AxisParams, DriveParams, GearParams, JointParams, MotorParams};
pub use plane::{FocalPlane, ParallelSplit};
pub use segment::{Received, Segment};
