//! Typed errors of the robot database.

use std::path::PathBuf;

use rusqlite::ErrorCode;
use thiserror::Error;

/// Everything that can go wrong with the robot database.
///
/// The first group is about the file itself: each says what the file is and that it was left
/// as it was. The store never writes to a file it did not recognise as a Tessera database.
#[derive(Debug, Error)]
pub enum StoreError {
    /// An explicitly named database does not exist (only `create` makes one).
    #[error(
        "no robot database at {path}: create one with `tessera db init --db {path} --layout NAME`"
    )]
    NotFound {
        /// The path asked for.
        path: PathBuf,
    },
    /// `create` on a path that already holds something.
    #[error("{path} already exists; the robot database is never created over another file")]
    AlreadyExists {
        /// The path asked for.
        path: PathBuf,
    },
    /// The path is a directory or another non-file.
    #[error("{path} is not a regular file")]
    NotAFile {
        /// The path asked for.
        path: PathBuf,
    },
    /// The file does not start with the SQLite header.
    #[error(
        "{path} is not an SQLite database ({what}); it was not opened for writing and is unchanged"
    )]
    NotSqlite {
        /// The path asked for.
        path: PathBuf,
        /// What was found instead.
        what: String,
    },
    /// An SQLite database of another program (or an empty one).
    #[error(
        "{path} is an SQLite database but not a Tessera robot database (application id {application_id:#010x}, tables: {tables}); it was left unchanged"
    )]
    Foreign {
        /// The path asked for.
        path: PathBuf,
        /// Its `PRAGMA application_id`.
        application_id: u32,
        /// Its first table names, comma-separated (or `none`).
        tables: String,
    },
    /// A Tessera database written by a newer program.
    #[error(
        "{path} has schema version {found}, newer than this program knows ({known}); use a newer tessera (the file was left unchanged)"
    )]
    TooNew {
        /// The path asked for.
        path: PathBuf,
        /// Its `PRAGMA user_version`.
        found: u32,
        /// The newest version this program can migrate to.
        known: u32,
    },
    /// SQLite reports the file as damaged.
    #[error(
        "the robot database is corrupt ({detail}); restore a backup (docs/database.md), the file was not modified"
    )]
    Corrupt {
        /// SQLite's message.
        detail: String,
    },
    /// Another connection holds the write lock longer than the busy timeout.
    #[error("the robot database is busy (another process is writing): {detail}")]
    Busy {
        /// SQLite's message.
        detail: String,
    },
    /// Any other SQLite failure.
    #[error("robot database: {0}")]
    Sqlite(rusqlite::Error),
    /// Reading or creating the file or its directory failed.
    #[error("{path}: {source}")]
    Io {
        /// The path involved.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// No default location could be worked out.
    #[error(
        "no default database location: set TESSERA_DB, XDG_DATA_HOME or HOME, or pass --db PATH"
    )]
    NoDefaultPath,
    /// The database holds no focal plane yet.
    #[error("the robot database holds no focal plane yet: run `tessera db init --layout NAME`")]
    NotInitialised,
    /// `init` on a database that already holds a focal plane.
    #[error("the robot database already holds layout `{layout}` ({robots} robots)")]
    AlreadyInitialised {
        /// Its layout.
        layout: String,
        /// Its robot count.
        robots: usize,
    },
    /// The layout given does not match the database's robots.
    #[error("layout mismatch: {0}")]
    LayoutMismatch(String),
    /// A robot named by index, address or UID that the database does not hold.
    #[error("no robot {0} in the database")]
    UnknownRobot(String),
    /// A robot name that is not an index, an address or a UID.
    #[error(
        "`{0}` names no robot: use an index (17), a bus address (s0.m1.b2.p3) or a 24-digit hex UID"
    )]
    BadRobotName(String),
    /// A calibration version named by number or tag that does not exist.
    #[error("no calibration version `{0}`")]
    UnknownVersion(String),
    /// A UID that is already another robot's.
    #[error("UID {uid} already belongs to robot {robot}")]
    UidInUse {
        /// The UID.
        uid: String,
        /// The robot that has it.
        robot: usize,
    },
    /// A value outside its physical or stored range.
    #[error("invalid {what}: {detail}")]
    Invalid {
        /// Which value.
        what: String,
        /// Why.
        detail: String,
    },
    /// A calibration file that cannot be imported (nothing was written).
    #[error("{source_name}, {location}: {detail} (nothing was imported)")]
    Import {
        /// File name or `stdin`.
        source_name: String,
        /// Line or record.
        location: String,
        /// What was wrong.
        detail: String,
    },
}

impl StoreError {
    /// An [`StoreError::Invalid`] value.
    pub fn invalid(what: impl Into<String>, detail: impl Into<String>) -> Self {
        Self::Invalid {
            what: what.into(),
            detail: detail.into(),
        }
    }
}

impl From<rusqlite::Error> for StoreError {
    fn from(e: rusqlite::Error) -> Self {
        match e.sqlite_error_code() {
            Some(ErrorCode::DatabaseCorrupt | ErrorCode::NotADatabase) => Self::Corrupt {
                detail: e.to_string(),
            },
            Some(ErrorCode::DatabaseBusy | ErrorCode::DatabaseLocked) => Self::Busy {
                detail: e.to_string(),
            },
            _ => Self::Sqlite(e),
        }
    }
}

/// Result of the store.
pub type Result<T, E = StoreError> = std::result::Result<T, E>;
