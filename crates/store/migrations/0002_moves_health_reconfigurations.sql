-- Schema version 2: what the robots did. Reconfiguration records, move history, health counters.
-- Applied once, in one transaction, by tessera-store. Never edit a released migration: add one.

-- One closed-loop reconfiguration: its field and the totals of its report.
CREATE TABLE reconfigurations (
    id                  INTEGER PRIMARY KEY,
    started_ms          INTEGER NOT NULL,
    layout              TEXT NOT NULL,
    field               TEXT NOT NULL,
    robots              INTEGER NOT NULL,
    targeted            INTEGER NOT NULL,
    tolerance_um        REAL NOT NULL,
    failures            INTEGER NOT NULL,
    preload_planning_s  REAL,
    preload_upload_s    REAL
) STRICT;

-- One iteration (0 = blind move, then corrections): accuracy and time split.
CREATE TABLE reconfiguration_iterations (
    reconfiguration  INTEGER NOT NULL REFERENCES reconfigurations(id),
    iteration        INTEGER NOT NULL,
    moved            INTEGER NOT NULL,
    held             INTEGER NOT NULL,
    wraps            INTEGER NOT NULL,
    failures         INTEGER NOT NULL,
    count            INTEGER NOT NULL,
    rms_um           REAL NOT NULL,
    p90_um           REAL NOT NULL,
    max_um           REAL NOT NULL,
    within           REAL NOT NULL,
    true_count       INTEGER,
    true_rms_um      REAL,
    true_p90_um      REAL,
    true_max_um      REAL,
    true_within      REAL,
    planning_s       REAL NOT NULL,
    upload_s         REAL NOT NULL,
    motion_s         REAL NOT NULL,
    fvc_s            REAL NOT NULL,
    processing_s     REAL NOT NULL,
    PRIMARY KEY (reconfiguration, iteration)
) STRICT;

-- A batch of moves played together (one sync pulse): one iteration of one field.
CREATE TABLE move_batches (
    id               INTEGER PRIMARY KEY,
    at_ms            INTEGER NOT NULL,
    source           TEXT NOT NULL CHECK (source IN ('reconfiguration', 'campaign', 'manual')),
    field            TEXT NOT NULL,
    iteration        INTEGER NOT NULL,
    reconfiguration  INTEGER REFERENCES reconfigurations(id)
) STRICT;

-- One robot's move in a batch. measured_*: the FVC's measured fibre position (NULL: not
-- seen); residual_*: the loop's estimate of the fibre minus the target, um (NULL: none).
CREATE TABLE moves (
    id              INTEGER PRIMARY KEY,
    batch           INTEGER NOT NULL REFERENCES move_batches(id),
    robot           INTEGER NOT NULL REFERENCES robots(id),
    target_x_mm     REAL NOT NULL,
    target_y_mm     REAL NOT NULL,
    alpha_deg       REAL NOT NULL,
    beta_deg        REAL NOT NULL,
    measured_x_mm   REAL,
    measured_y_mm   REAL,
    residual_x_um   REAL,
    residual_y_um   REAL,
    CHECK ((measured_x_mm IS NULL) = (measured_y_mm IS NULL)),
    CHECK ((residual_x_um IS NULL) = (residual_y_um IS NULL))
) STRICT;
CREATE UNIQUE INDEX moves_robot_batch ON moves(robot, batch);

-- Cumulative counters per robot since since_ms.
CREATE TABLE health (
    robot          INTEGER PRIMARY KEY REFERENCES robots(id),
    since_ms       INTEGER NOT NULL,
    updated_ms     INTEGER NOT NULL,
    moves          INTEGER NOT NULL DEFAULT 0,
    reversals      INTEGER NOT NULL DEFAULT 0,
    collisions     INTEGER NOT NULL DEFAULT 0,
    timeouts       INTEGER NOT NULL DEFAULT 0,
    datum_ok       INTEGER NOT NULL DEFAULT 0,
    datum_failed   INTEGER NOT NULL DEFAULT 0,
    faults         INTEGER NOT NULL DEFAULT 0
) STRICT;
