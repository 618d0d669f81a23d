//! Schema migrations, from an empty file to [`SCHEMA_VERSION`].
//!
//! The schema version is SQLite's `PRAGMA user_version`; `PRAGMA application_id` marks the
//! file as a Tessera robot database ([`APPLICATION_ID`]). Migration `n` takes version `n - 1`
//! to `n` in its own IMMEDIATE transaction, together with the `user_version` bump, so a
//! crash leaves the file at a whole version. Released migrations are never edited (a test
//! pins their text); a schema change is a new file appended to [`MIGRATIONS`].

use rusqlite::{Connection, TransactionBehavior};

use crate::error::Result;

/// `PRAGMA application_id` of a Tessera robot database: ASCII `TSRA`.
pub const APPLICATION_ID: u32 = u32::from_be_bytes(*b"TSRA");

/// One schema step.
#[derive(Debug, Clone, Copy)]
pub struct Migration {
    /// The version it produces.
    pub version: u32,
    /// File name under `crates/store/migrations/`.
    pub name: &'static str,
    /// Its SQL.
    pub sql: &'static str,
}

/// Every migration, in order; `MIGRATIONS[i].version == i + 1`.
pub const MIGRATIONS: [Migration; 4] = [
    Migration {
        version: 1,
        name: "0001_robots_calibrations.sql",
        sql: include_str!("../migrations/0001_robots_calibrations.sql"),
    },
    Migration {
        version: 2,
        name: "0002_moves_health_reconfigurations.sql",
        sql: include_str!("../migrations/0002_moves_health_reconfigurations.sql"),
    },
    Migration {
        version: 3,
        name: "0003_firmware_replacements.sql",
        sql: include_str!("../migrations/0003_firmware_replacements.sql"),
    },
    Migration {
        version: 4,
        name: "0004_move_approach.sql",
        sql: include_str!("../migrations/0004_move_approach.sql"),
    },
];

/// The schema version this program writes and reads.
pub const SCHEMA_VERSION: u32 = MIGRATIONS.len() as u32;

/// The file's `user_version`.
pub fn schema_version(conn: &Connection) -> Result<u32> {
    let v: i64 = conn.pragma_query_value(None, "user_version", |r| r.get(0))?;
    Ok(u32::try_from(v).unwrap_or(u32::MAX))
}

/// The file's `application_id`.
pub fn application_id(conn: &Connection) -> Result<u32> {
    let v: i64 = conn.pragma_query_value(None, "application_id", |r| r.get(0))?;
    // application_id is a signed 32-bit integer in the header; read back its bits.
    Ok(v as i32 as u32)
}

/// Applies the migrations after the file's version up to `target` (at most
/// [`SCHEMA_VERSION`]), each in its own transaction. Returns the versions applied.
///
/// Safe against a second process migrating the same file at once: each step re-reads the
/// version inside its write transaction and skips what the other already did.
pub fn migrate_to(conn: &mut Connection, target: u32) -> Result<Vec<u32>> {
    let mut applied = Vec::new();
    for m in MIGRATIONS.iter().take(target as usize) {
        let tx = conn.transaction_with_behavior(TransactionBehavior::Immediate)?;
        if schema_version(&tx)? >= m.version {
            continue;
        }
        tx.execute_batch(m.sql)?;
        if m.version == 1 {
            // The header stores a signed 32-bit value; write the same bits.
            tx.pragma_update(None, "application_id", APPLICATION_ID as i32)?;
        }
        tx.pragma_update(None, "user_version", m.version)?;
        tx.commit()?;
        applied.push(m.version);
    }
    Ok(applied)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// FNV-1a, 64 bits: enough to notice an edit.
    fn fnv1a(s: &str) -> u64 {
        s.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
            (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
        })
    }

    /// Released migrations are append-only: a database written by an earlier program went
    /// through exactly this SQL, so editing it would leave two different schemas with the
    /// same version. To change the schema, add a migration and pin its hash here.
    #[test]
    fn released_migrations_are_unchanged() {
        let pinned: [u64; 4] = [
            0x308f_f721_4e1a_19b0,
            0x5118_c391_ce9b_c237,
            0x495e_4d9e_4086_df96,
            0x4613_9963_ea0d_cf37,
        ];
        for (m, want) in MIGRATIONS.iter().zip(pinned) {
            let got = fnv1a(&m.sql.replace("\r\n", "\n"));
            assert_eq!(got, want, "{} changed: hash {got:#018x}", m.name);
        }
    }

    /// The address CHECKs of schema 1 are the protocol's bus limits (SQL cannot name them).
    #[test]
    fn address_checks_are_the_protocols_limits() {
        use tessera_protocol::id::{BOARDS_PER_MODULE, MODULES_PER_SEGMENT, POSITIONERS_PER_BOARD};
        let sql = MIGRATIONS[0].sql;
        for (column, count) in [
            ("module_in_segment", MODULES_PER_SEGMENT),
            ("board", BOARDS_PER_MODULE),
            ("positioner", POSITIONERS_PER_BOARD),
        ] {
            let check = format!("CHECK ({column} BETWEEN 0 AND {})", count - 1);
            assert!(
                sql.contains(&check),
                "`{check}` not in {}",
                MIGRATIONS[0].name
            );
        }
    }

    #[test]
    fn versions_are_consecutive() {
        for (i, m) in MIGRATIONS.iter().enumerate() {
            assert_eq!(m.version as usize, i + 1, "{}", m.name);
            assert!(m.name.starts_with(&format!("{:04}_", m.version)));
        }
    }

    #[test]
    fn migrating_twice_applies_nothing_the_second_time() {
        let mut c = Connection::open_in_memory().unwrap();
        assert_eq!(
            migrate_to(&mut c, SCHEMA_VERSION).unwrap(),
            vec![1, 2, 3, 4]
        );
        assert!(migrate_to(&mut c, SCHEMA_VERSION).unwrap().is_empty());
        assert_eq!(schema_version(&c).unwrap(), SCHEMA_VERSION);
        assert_eq!(application_id(&c).unwrap(), APPLICATION_ID);
    }
}
