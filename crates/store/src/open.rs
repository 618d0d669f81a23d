//! Opening the database: where it lives, recognising the file before anything writes to it,
//! connection settings, migration.
//!
//! A file is written only after it was recognised as a Tessera robot database: its first 16
//! bytes must be the SQLite header, and a read-only connection must find Tessera's
//! `application_id` and a schema version this program knows. Anything else (another
//! program's SQLite file, a text file, a damaged file, a newer schema) is a typed error and
//! the file's bytes stay as they were.

use std::fs::{File, OpenOptions};
use std::io::Read;
use std::path::{Path, PathBuf};
use std::time::Duration;

use rusqlite::{Connection, OpenFlags};

use crate::error::{Result, StoreError};
use crate::migrate::{self, APPLICATION_ID, SCHEMA_VERSION};

/// The first 16 bytes of every SQLite database file (sqlite.org/fileformat.html, 1.3).
const SQLITE_MAGIC: &[u8; 16] = b"SQLite format 3\0";

/// How long a connection waits for another one's write lock before [`StoreError::Busy`].
/// ASSUMPTION: 10 s, longer than any single write here so that concurrent processes queue
/// instead of failing. The longest writes measured (`examples/wst_write_rate.rs`, dev
/// profile, 2 shared cores): initialising a WST plane 2.1 s, a full calibration version
/// 1.4 s, one iteration's 32,004 moves 0.39 s.
pub const BUSY_TIMEOUT: Duration = Duration::from_secs(10);

/// The robot database: one SQLite file.
///
/// Every method that writes does so in one transaction: it either happens whole or not at
/// all, even if the process is killed in the middle.
#[derive(Debug)]
pub struct Store {
    pub(crate) conn: Connection,
    path: PathBuf,
}

/// Where the database lives when no `--db PATH` is given, in order of precedence:
/// `$TESSERA_DB`; `$XDG_DATA_HOME/tessera/robots.sqlite`; `$HOME/.local/share/tessera/robots.sqlite`.
///
/// Why not the working directory: the database is what Tessera has learned about the
/// hardware; a command run from another directory must find the same file, not silently
/// start a second, empty one. The XDG data directory is where a user's persistent
/// application data belongs; a telescope installation sets `TESSERA_DB` (for example to
/// `/var/lib/tessera/robots.sqlite`) once for every process.
pub fn default_path() -> Result<PathBuf> {
    let var = |k: &str| std::env::var_os(k).filter(|v| !v.is_empty());
    if let Some(p) = var("TESSERA_DB") {
        return Ok(PathBuf::from(p));
    }
    let base = match var("XDG_DATA_HOME") {
        Some(x) => PathBuf::from(x),
        None => PathBuf::from(var("HOME").ok_or(StoreError::NoDefaultPath)?).join(".local/share"),
    };
    Ok(base.join("tessera").join("robots.sqlite"))
}

impl Store {
    /// Opens an existing Tessera database and migrates it to [`SCHEMA_VERSION`].
    /// A missing file is [`StoreError::NotFound`]; nothing is created.
    pub fn open(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let version = identify(path)?;
        let mut store = Self::connect(path, OpenFlags::SQLITE_OPEN_READ_WRITE)?;
        if version < SCHEMA_VERSION {
            migrate::migrate_to(&mut store.conn, SCHEMA_VERSION)?;
        }
        Ok(store)
    }

    /// Opens an existing Tessera database for reading only (no migration, no write; a file
    /// of an older schema is refused with a message to open it once read-write).
    pub fn open_read_only(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let version = identify(path)?;
        if version < SCHEMA_VERSION {
            return Err(StoreError::invalid(
                "schema version",
                format!(
                    "{} has schema version {version}; open it once read-write to migrate it to {SCHEMA_VERSION}",
                    path.display()
                ),
            ));
        }
        Self::connect(path, OpenFlags::SQLITE_OPEN_READ_ONLY)
    }

    /// Creates a new, empty Tessera database at the newest schema. The path must not exist.
    pub fn create(path: impl AsRef<Path>) -> Result<Self> {
        Self::create_at_version(path.as_ref(), SCHEMA_VERSION)
    }

    /// Opens `path` if it exists, else creates it (and its directory). Meant for the
    /// [`default_path`]; an explicit `--db PATH` should use [`Store::open`] or
    /// [`Store::create`] so that a typing error does not make a new, empty database.
    pub fn open_or_create(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        if path.exists() {
            return Self::open(path);
        }
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|source| StoreError::Io {
                path: dir.to_path_buf(),
                source,
            })?;
        }
        Self::create(path)
    }

    /// Creates a database at schema `version` (tests of migrations from every earlier schema).
    #[doc(hidden)]
    pub fn create_at_version(path: &Path, version: u32) -> Result<Self> {
        // create_new: atomically refuse an existing file (no check-then-create race).
        OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(path)
            .map_err(|source| match source.kind() {
                std::io::ErrorKind::AlreadyExists => StoreError::AlreadyExists {
                    path: path.to_path_buf(),
                },
                _ => StoreError::Io {
                    path: path.to_path_buf(),
                    source,
                },
            })?;
        let mut store = Self::connect(path, OpenFlags::SQLITE_OPEN_READ_WRITE)?;
        migrate::migrate_to(&mut store.conn, version.min(SCHEMA_VERSION))?;
        Ok(store)
    }

    fn connect(path: &Path, flags: OpenFlags) -> Result<Self> {
        let flags = flags | OpenFlags::SQLITE_OPEN_NO_MUTEX | OpenFlags::SQLITE_OPEN_NOFOLLOW;
        let conn = Connection::open_with_flags(path, flags)?;
        conn.busy_timeout(BUSY_TIMEOUT)?;
        conn.pragma_update(None, "foreign_keys", true)?;
        if !flags.contains(OpenFlags::SQLITE_OPEN_READ_ONLY) {
            // WAL: readers never block the writer nor see half a transaction; a killed
            // writer's uncommitted frames are ignored on the next open. FULL: a commit is on
            // disk when it returns (power loss included), at one fsync per transaction.
            let mode: String =
                conn.pragma_update_and_check(None, "journal_mode", "wal", |r| r.get(0))?;
            if !mode.eq_ignore_ascii_case("wal") {
                return Err(StoreError::invalid(
                    "journal mode",
                    format!(
                        "SQLite refused WAL mode (got `{mode}`) on {}",
                        path.display()
                    ),
                ));
            }
            conn.pragma_update(None, "synchronous", "FULL")?;
        }
        Ok(Self {
            conn,
            path: path.to_path_buf(),
        })
    }

    /// A write transaction that takes the write lock at once (`BEGIN IMMEDIATE`). A deferred
    /// one that reads first and then writes cannot wait for another writer: in WAL mode its
    /// snapshot is then stale and SQLite fails it at once with `SQLITE_BUSY_SNAPSHOT`
    /// (sqlite.org/wal.html, "Sometimes Queries Return SQLITE_BUSY In WAL Mode"); an
    /// immediate one waits up to [`BUSY_TIMEOUT`] instead.
    pub(crate) fn write_tx(&mut self) -> rusqlite::Result<rusqlite::Transaction<'_>> {
        self.conn
            .transaction_with_behavior(rusqlite::TransactionBehavior::Immediate)
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The schema version of the open file.
    pub fn schema_version(&self) -> Result<u32> {
        migrate::schema_version(&self.conn)
    }

    /// SQLite's full `integrity_check` (reads the whole file): `Ok(())` or
    /// [`StoreError::Corrupt`] with SQLite's findings.
    pub fn check(&self) -> Result<()> {
        let mut stmt = self.conn.prepare("PRAGMA integrity_check")?;
        let rows: Vec<String> = stmt
            .query_map([], |r| r.get(0))?
            .collect::<rusqlite::Result<_>>()?;
        if rows.len() == 1 && rows[0] == "ok" {
            let fk: Vec<String> = self
                .conn
                .prepare("PRAGMA foreign_key_check")?
                .query_map([], |r| r.get::<_, String>(0))?
                .collect::<rusqlite::Result<_>>()?;
            if fk.is_empty() {
                return Ok(());
            }
            return Err(StoreError::Corrupt {
                detail: format!("foreign keys broken in tables {}", fk.join(", ")),
            });
        }
        Err(StoreError::Corrupt {
            detail: rows.into_iter().take(10).collect::<Vec<_>>().join("; "),
        })
    }

    /// A consistent copy of the whole database into the new file `dest` (`VACUUM INTO`):
    /// safe while other processes read and write.
    pub fn backup_to(&self, dest: impl AsRef<Path>) -> Result<()> {
        let dest = dest.as_ref();
        if dest.exists() {
            return Err(StoreError::AlreadyExists {
                path: dest.to_path_buf(),
            });
        }
        let d = dest.to_str().ok_or_else(|| {
            StoreError::invalid("backup path", format!("{} is not UTF-8", dest.display()))
        })?;
        self.conn.execute("VACUUM INTO ?1", [d])?;
        Ok(())
    }
}

/// Recognises `path` as a Tessera database without writing to it; returns its version.
fn identify(path: &Path) -> Result<u32> {
    let meta = std::fs::metadata(path).map_err(|source| match source.kind() {
        std::io::ErrorKind::NotFound => StoreError::NotFound {
            path: path.to_path_buf(),
        },
        _ => StoreError::Io {
            path: path.to_path_buf(),
            source,
        },
    })?;
    if !meta.is_file() {
        return Err(StoreError::NotAFile {
            path: path.to_path_buf(),
        });
    }
    check_magic(path, meta.len())?;
    let conn = Connection::open_with_flags(
        path,
        OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX,
    )?;
    let app = migrate::application_id(&conn)?;
    let version = migrate::schema_version(&conn)?;
    if app != APPLICATION_ID {
        let mut stmt = conn
            .prepare("SELECT name FROM sqlite_master WHERE type = 'table' ORDER BY name LIMIT 9")?;
        let names: Vec<String> = stmt
            .query_map([], |r| r.get(0))?
            .collect::<rusqlite::Result<_>>()?;
        let tables = match names.len() {
            0 => "none".to_string(),
            9 => format!("{}, ...", names[..8].join(", ")),
            _ => names.join(", "),
        };
        return Err(StoreError::Foreign {
            path: path.to_path_buf(),
            application_id: app,
            tables,
        });
    }
    if version > SCHEMA_VERSION {
        return Err(StoreError::TooNew {
            path: path.to_path_buf(),
            found: version,
            known: SCHEMA_VERSION,
        });
    }
    // Reading the schema parses page 1 and the table roots: a damaged header or schema
    // table shows here rather than at the first write.
    conn.query_row("SELECT count(*) FROM sqlite_master", [], |r| {
        r.get::<_, i64>(0)
    })?;
    Ok(version)
}

fn check_magic(path: &Path, len: u64) -> Result<()> {
    let not = |what: String| StoreError::NotSqlite {
        path: path.to_path_buf(),
        what,
    };
    if len == 0 {
        return Err(not("the file is empty".into()));
    }
    let mut head = [0u8; 16];
    let mut f = File::open(path).map_err(|source| StoreError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let n = f.read(&mut head).map_err(|source| StoreError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    if n < 16 || &head != SQLITE_MAGIC {
        let shown: String = head[..n]
            .iter()
            .map(|b| {
                if b.is_ascii_graphic() || *b == b' ' {
                    char::from(*b)
                } else {
                    '.'
                }
            })
            .collect();
        return Err(not(format!(
            "{len} bytes starting `{shown}`, not the SQLite header"
        )));
    }
    Ok(())
}
