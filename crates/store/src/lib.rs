//! The Tessera robot database: what the focal plane has learned about each of its robots,
//! kept between commands in one SQLite file.
//!
//! It holds the robots (UID, bus address, lattice site, operational state with reason and
//! time), their versioned calibrations (kinematics, backlash, gear scale and datum offset per
//! axis, each with its fit uncertainty), the move history, health counters, reconfiguration
//! records and each node's firmware version. `docs/database.md` has the schema, the default
//! location, backups and the `tessera db` command.
//!
//! # API for the host
//!
//! | need | call |
//! |---|---|
//! | open the database | [`Store::open`] (existing, migrates), [`Store::create`] (new only), [`Store::open_or_create`] (the default path), [`Store::open_read_only`], [`default_path`] |
//! | a new focal plane | [`Store::init_layout`] (robots of a layout, nominal calibration version `nominal`) |
//! | the plane is this layout | [`Store::check_layout`] |
//! | current calibration of every robot | [`Store::current_calibrations`] (by robot index), [`Store::apply_current_calibrations`] (into a `Layout`) |
//! | which robots to command | [`Store::robots`] -> [`RobotRecord::state`]; [`RobotState::is_fixed_obstacle`], [`RobotState::takes_targets`], [`RobotState::is_corrected`] |
//! | a campaign's or refinement's result | [`Store::add_calibration_version`] with a [`NewVersion`] |
//! | log an iteration's moves | [`Store::append_moves`] ([`MoveBatch`], [`MoveRecord`]), one transaction |
//! | fit from history | [`Store::moves_after`] (a robot's moves since a calibration), [`Store::moves_of`], [`Store::batch_moves`] |
//! | count what a fleet command did | [`Store::add_health`] ([`HealthDelta`]), one transaction |
//! | record a reconfiguration | [`Store::record_reconfiguration`] ([`ReconfigurationRecord`]) |
//! | discovery and identify results | [`Store::record_discovery`], [`Store::record_firmware`] |
//! | exchange and compare | [`Store::export_calibrations_csv`], [`Store::calibration_document`], [`Store::parse_calibrations_csv`], [`Store::parse_calibrations_json`] (CSV like SDSS-V's `positionerTable`, JSON), [`Store::diff_versions`] |
//! | operator actions | [`Store::set_state`], [`Store::replace_robot`], [`Store::flag_for_campaign`], [`Store::robots_needing_campaign`] |
//!
//! Every method that writes does it in one transaction. Time stamps are passed in
//! ([`Timestamp::now`] or a simulation's clock).
//!
//! ```
//! use tessera_geometry::{InstrumentConfig, Layout};
//! use tessera_store::{RobotState, Store, Timestamp};
//! let dir = tempfile::tempdir()?;
//! let layout = Layout::module(InstrumentConfig::tessera())?;
//! let mut db = Store::create(dir.path().join("robots.sqlite"))?;
//! db.init_layout(&layout, Timestamp::now())?;
//! db.set_state(5, RobotState::Disabled, "alpha motor open circuit", Timestamp::now())?;
//! let cals = db.current_calibrations(&layout)?;
//! assert_eq!(cals.len(), 63);
//! assert_eq!(cals[5].map(|c| c.geometry()), Some(layout.robots[5].calibration));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod calibration;
pub mod diff;
pub mod error;
pub mod exchange;
pub mod history;
pub mod migrate;
pub mod open;
pub mod records;
pub mod robots;
pub mod types;
pub mod versions;

pub use calibration::{Calibration, CalibrationParams, FitQuality, PARAM_COUNT, PARAMS, ParamInfo};
pub use diff::{ParamChange, ParamSummary, RobotDiff, VersionDiff};
pub use error::{Result, StoreError};
pub use exchange::{CalibrationDocument, RobotCalibrationEntry};
pub use history::{
    Health, HealthDelta, HealthTotals, MoveBatch, MoveRecord, MoveSource, StoredMove,
};
pub use migrate::{APPLICATION_ID, SCHEMA_VERSION};
pub use open::{Store, default_path};
pub use records::{AccuracyStats, IterationRecord, NodeFirmware, ReconfigurationRecord, TimeSplit};
pub use robots::{DiscoveryOutcome, Replacement, RobotRecord, StateChange};
pub use types::{RobotKey, RobotState, Timestamp, Uid, parse_address};
pub use versions::{NewVersion, StoredCalibration, VersionId, VersionInfo};
