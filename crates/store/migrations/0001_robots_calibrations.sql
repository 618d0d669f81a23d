-- Schema version 1: the focal plane's robots, their states and their versioned calibrations.
-- Applied once, in one transaction, by tessera-store. Never edit a released migration: add one.

CREATE TABLE meta (
    key   TEXT PRIMARY KEY NOT NULL,
    value TEXT NOT NULL
) STRICT;

-- One row per positioner of the layout; id is the layout's robot index.
CREATE TABLE robots (
    id                  INTEGER PRIMARY KEY CHECK (id >= 0),
    segment             INTEGER CHECK (segment BETWEEN 0 AND 65535),
    module_in_segment   INTEGER CHECK (module_in_segment BETWEEN 0 AND 11),
    board               INTEGER CHECK (board BETWEEN 0 AND 2),
    positioner          INTEGER CHECK (positioner BETWEEN 0 AND 20),
    site_q              INTEGER NOT NULL,
    site_r              INTEGER NOT NULL,
    nominal_x_mm        REAL NOT NULL,
    nominal_y_mm        REAL NOT NULL,
    uid                 TEXT UNIQUE
        CHECK (uid IS NULL OR (length(uid) = 24 AND uid NOT GLOB '*[^0-9a-f]*')),
    state               TEXT NOT NULL DEFAULT 'enabled'
        CHECK (state IN ('enabled', 'disabled', 'offline', 'open-loop',
                         'no-collision-detection', 'broken-fibre')),
    state_reason        TEXT NOT NULL DEFAULT '',
    state_since_ms      INTEGER NOT NULL,
    current_calibration INTEGER REFERENCES calibrations(id),
    needs_campaign      INTEGER NOT NULL DEFAULT 0 CHECK (needs_campaign IN (0, 1)),
    CHECK ((segment IS NULL) = (module_in_segment IS NULL)
       AND (segment IS NULL) = (board IS NULL)
       AND (segment IS NULL) = (positioner IS NULL)),
    UNIQUE (segment, module_in_segment, board, positioner)
) STRICT;

-- Every state change, newest last (the robots row holds the current one).
CREATE TABLE state_changes (
    id        INTEGER PRIMARY KEY,
    robot     INTEGER NOT NULL REFERENCES robots(id),
    at_ms     INTEGER NOT NULL,
    state     TEXT NOT NULL,
    reason    TEXT NOT NULL
) STRICT;
CREATE INDEX state_changes_robot ON state_changes(robot, id);

-- A calibration version: one campaign, one refinement, one import. It may cover any subset
-- of the robots.
CREATE TABLE calibration_versions (
    id          INTEGER PRIMARY KEY,
    created_ms  INTEGER NOT NULL,
    provenance  TEXT NOT NULL,
    tag         TEXT UNIQUE,
    note        TEXT NOT NULL DEFAULT ''
) STRICT;

-- One robot's calibration in one version. Value columns are NOT NULL; each *_sigma is the
-- 1-sigma fit uncertainty (NULL: not fitted, e.g. nominal).
CREATE TABLE calibrations (
    id                           INTEGER PRIMARY KEY,
    version                      INTEGER NOT NULL REFERENCES calibration_versions(id),
    robot                        INTEGER NOT NULL REFERENCES robots(id),
    uid                          TEXT,
    archived_ms                  INTEGER,
    centre_x_mm                  REAL NOT NULL,
    centre_y_mm                  REAL NOT NULL,
    alpha_arm_mm                 REAL NOT NULL,
    beta_arm_mm                  REAL NOT NULL,
    alpha_zero_deg               REAL NOT NULL,
    beta_zero_deg                REAL NOT NULL,
    alpha_backlash_deg           REAL NOT NULL,
    beta_backlash_deg            REAL NOT NULL,
    alpha_gear_scale             REAL NOT NULL,
    beta_gear_scale              REAL NOT NULL,
    alpha_datum_offset_deg       REAL NOT NULL,
    beta_datum_offset_deg        REAL NOT NULL,
    centre_x_mm_sigma            REAL,
    centre_y_mm_sigma            REAL,
    alpha_arm_mm_sigma           REAL,
    beta_arm_mm_sigma            REAL,
    alpha_zero_deg_sigma         REAL,
    beta_zero_deg_sigma          REAL,
    alpha_backlash_deg_sigma     REAL,
    beta_backlash_deg_sigma      REAL,
    alpha_gear_scale_sigma       REAL,
    beta_gear_scale_sigma        REAL,
    alpha_datum_offset_deg_sigma REAL,
    beta_datum_offset_deg_sigma  REAL,
    fit_rms_um                   REAL,
    fit_points                   INTEGER,
    UNIQUE (version, robot)
) STRICT;
CREATE INDEX calibrations_robot ON calibrations(robot, version);
