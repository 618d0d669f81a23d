//! # tessera-host
//!
//! Fleet control of a Tessera focal plane: the transports that reach each CAN segment, the
//! request engine that talks to thousands of positioners over all segments at once, the fleet
//! commands (discovery, status, datum, moves, trajectories, firmware update) and the
//! closed-loop reconfiguration.
//!
//! ```text
//! reconfig  (targets -> IK -> tessera-planner -> upload -> sync start -> FVC -> metrology -> corrections)
//!    |
//! fleet     FocalPlane: layout + one engine per segment; status, datum, goto, upload, arm/start,
//!    |      stop, telemetry, config, low power, discovery, firmware update
//! engine    SegmentEngine: sequence numbers, matching, retries, group collection, events, safety
//!    |      Fleet: every segment driven at once (a scoped thread each)
//! transport Transport: sim (protocol-level virtual positioners) | twin (tessera-twin) |
//!           SocketCAN | slcan over a serial device | candump -L record / replay
//! ```
//!
//! # API overview
//!
//! | need | call |
//! |---|---|
//! | a simulated focal plane | [`sim::SimFocalPlane::new`] with a [`sim::SimConfig`] (error sources, bus faults, seed); [`sim::SimFocalPlane::transports`] |
//! | the digital twin as buses | [`transport::twin::TwinTransport::all`] on a shared `tessera_twin::FocalPlane` |
//! | hardware | [`transport::socketcan::SocketCan::open`], [`transport::slcan::Slcan::open`] on a [`transport::slcan::PosixSerial`] |
//! | record a session | [`transport::candump::Recorder`]; replay with [`transport::candump::Replay`] |
//! | talk to one segment | [`engine::SegmentEngine`]: `request`, `request_ok`, `request_many`, `broadcast`, `probe`, `submit`/`collect`, `wait`, `take_events` |
//! | a whole focal plane | [`fleet::FocalPlane::new`] (layout + one transport per segment); then `status`, `positions`, `datum`, `goto`, `upload`, `arm_and_start`, `wait_idle`, `stop_all`, `telemetry`, `configure`, `low_power`, `update_firmware` |
//! | first boot | [`fleet::discovery::discover_segment`] with a UID map ([`fleet::discovery::read_uid_map`]) |
//! | firmware images | [`fleet::update::pack_image`]; [`fleet::FocalPlane::update_firmware`] with [`fleet::update::UpdateOptions`] and an [`fleet::update::UpdateProgress`] |
//! | the closed loop | [`reconfig::reconfigure`] with a [`reconfig::FiberViewCamera`] ([`reconfig::SimFvc`], [`reconfig::TwinFvc`]), targets from [`reconfig::targets`], a [`reconfig::ReconfigConfig`]; returns a [`reconfig::ReconfigReport`] (text, SVG quiver and histogram) |
//! | a calibration campaign | [`calibrate::run_campaign`] with [`calibrate::CampaignRobots`] and a [`calibrate::CampaignConfig`]; each robot's fit in [`calibrate::CampaignReport::robots`] |
//! | segment capacity | [`busload::analyse`] |
//!
//! Every failure names the robot (`s3.m2.b1.p7`: segment, module, board, positioner) and the
//! command ([`engine::CommandError`]); a robot that fails never stops the others. Times are
//! [`BusTime`] on each transport's clock: virtual for the simulations, so a run is exactly
//! repeatable from its seed.

pub mod busload;
pub mod calibrate;
pub mod engine;
pub mod fleet;
pub mod reconfig;
pub mod sim;
pub mod time;
pub mod transport;
pub mod twin;

pub use time::BusTime;
pub use transport::{BusStats, TimedFrame, Transport, TransportError};
