-- Schema version 3: each node's firmware, and robot replacements with what they archived.
-- Applied once, in one transaction, by tessera-store. Never edit a released migration: add one.

-- The firmware a node last reported (identify pages Version and Uid1).
CREATE TABLE node_firmware (
    robot        INTEGER PRIMARY KEY REFERENCES robots(id),
    firmware     INTEGER NOT NULL CHECK (firmware BETWEEN 0 AND 4294967295),
    protocol     INTEGER NOT NULL CHECK (protocol BETWEEN 0 AND 255),
    program      TEXT NOT NULL CHECK (program IN ('application', 'bootloader')),
    hardware_id  INTEGER CHECK (hardware_id BETWEEN 0 AND 65535),
    seen_ms      INTEGER NOT NULL
) STRICT;

-- A new unit (UID) at a robot's address. Its old calibrations are archived (archived_ms set),
-- its health counters move to health_archive, and the robot needs a calibration campaign.
CREATE TABLE replacements (
    id                    INTEGER PRIMARY KEY,
    robot                 INTEGER NOT NULL REFERENCES robots(id),
    at_ms                 INTEGER NOT NULL,
    old_uid               TEXT,
    new_uid               TEXT NOT NULL,
    reason                TEXT NOT NULL,
    archived_calibration  INTEGER REFERENCES calibrations(id)
) STRICT;

CREATE TABLE health_archive (
    replacement    INTEGER PRIMARY KEY REFERENCES replacements(id),
    robot          INTEGER NOT NULL REFERENCES robots(id),
    since_ms       INTEGER NOT NULL,
    updated_ms     INTEGER NOT NULL,
    moves          INTEGER NOT NULL,
    reversals      INTEGER NOT NULL,
    collisions     INTEGER NOT NULL,
    timeouts       INTEGER NOT NULL,
    datum_ok       INTEGER NOT NULL,
    datum_failed   INTEGER NOT NULL,
    faults         INTEGER NOT NULL
) STRICT;
