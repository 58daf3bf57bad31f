-- faultgrid orchestrator store. Applied migrations are never edited: add a new file instead.
-- Times are Unix milliseconds (orchestrator clock). Masks are 64-bit sets of episode offsets
-- within a job (bit k = episode first_episode + k), so shard_size <= 64.

-- A launched spec. `episodes` is the per-cell episode count: the sweep's episodes of a cell are
-- [0, episodes).
CREATE TABLE sweeps (
    id          INTEGER PRIMARY KEY AUTOINCREMENT,
    name        TEXT    NOT NULL,
    spec        TEXT    NOT NULL,  -- the SweepSpec as JSON, as launched
    scene_pack  TEXT    NOT NULL,
    episodes    INTEGER NOT NULL,
    state       TEXT    NOT NULL CHECK (state IN ('running', 'paused', 'cancelled')),
    skipped     TEXT    NOT NULL,  -- JSON list of SkippedCells
    created_at  INTEGER NOT NULL,
    updated_at  INTEGER NOT NULL
);

-- A content-addressed cell, shared by every sweep that contains it. Its jobs cover episodes
-- [0, planned); the counters cover all of them (kept in the report transaction), so a sweep whose
-- episode count is the cell's `planned` reads one row per cell for its results.
CREATE TABLE cells (
    pk          INTEGER PRIMARY KEY,
    id          TEXT    NOT NULL UNIQUE,  -- sha256 of CellDescription::canonical
    suite       TEXT    NOT NULL,
    task        TEXT    NOT NULL,         -- <suite>/<index>
    fault       TEXT    NOT NULL,         -- canonical fault string
    fault_kind  TEXT    NOT NULL,         -- none | lock | range | friction
    joint       INTEGER,                  -- NULL for the fault-free cell
    level       REAL,                     -- ratio or scale; NULL for none and lock
    backbone    TEXT    NOT NULL,
    calibrator  TEXT    NOT NULL,
    description TEXT    NOT NULL,         -- CellDescription JSON handed to workers
    planned      INTEGER NOT NULL DEFAULT 0,
    recorded     INTEGER NOT NULL DEFAULT 0,
    successes    INTEGER NOT NULL DEFAULT 0,
    infra_errors INTEGER NOT NULL DEFAULT 0
);

CREATE TABLE sweep_cells (
    sweep_id INTEGER NOT NULL REFERENCES sweeps(id),
    cell_pk  INTEGER NOT NULL REFERENCES cells(pk),
    PRIMARY KEY (sweep_id, cell_pk)
) WITHOUT ROWID;
CREATE INDEX sweep_cells_by_cell ON sweep_cells(cell_pk, sweep_id);

-- A shard of one cell's episodes: [first_episode, first_episode + episode_count).
-- Counters are kept here (in the same transaction as the episode rows) so progress and grouped
-- results read one row per job rather than one per episode.
CREATE TABLE jobs (
    id              INTEGER PRIMARY KEY,
    cell_pk         INTEGER NOT NULL REFERENCES cells(pk),
    first_episode   INTEGER NOT NULL,
    episode_count   INTEGER NOT NULL CHECK (episode_count BETWEEN 1 AND 64),
    state           TEXT    NOT NULL CHECK (state IN ('queued', 'leased', 'done', 'failed')),
    done_mask       INTEGER NOT NULL DEFAULT 0,  -- episodes recorded
    recorded        INTEGER NOT NULL DEFAULT 0,  -- popcount(done_mask)
    successes       INTEGER NOT NULL DEFAULT 0,
    infra_errors    INTEGER NOT NULL DEFAULT 0,
    failed_attempts INTEGER NOT NULL DEFAULT 0,  -- leases that ended or lapsed with work left
    UNIQUE (cell_pk, first_episode)
);
-- The claim order: early episodes of every cell before late episodes of any.
CREATE INDEX jobs_queue ON jobs(state, first_episode, id);

CREATE TABLE workers (
    id                TEXT    PRIMARY KEY,
    first_seen        INTEGER NOT NULL,
    last_seen         INTEGER NOT NULL,
    episodes_recorded INTEGER NOT NULL DEFAULT 0,
    infra_errors      INTEGER NOT NULL DEFAULT 0,
    info              TEXT    -- WorkerAnnounce JSON, when it sent one
);

-- At most one lease per job is 'active' (a claim only takes 'queued' jobs; ending or expiring a
-- lease is one transaction with re-queueing its job).
CREATE TABLE leases (
    id            INTEGER PRIMARY KEY AUTOINCREMENT,
    job_id        INTEGER NOT NULL REFERENCES jobs(id),
    worker_id     TEXT    NOT NULL,
    granted_mask  INTEGER NOT NULL,
    reported_mask INTEGER NOT NULL DEFAULT 0,
    state         TEXT    NOT NULL CHECK (state IN ('active', 'done', 'expired', 'released')),
    created_at    INTEGER NOT NULL,
    expires_at    INTEGER NOT NULL
);
CREATE INDEX leases_active ON leases(state, expires_at);
CREATE INDEX leases_by_worker ON leases(worker_id, state);
CREATE INDEX leases_by_job ON leases(job_id);

-- Exactly one outcome per (cell, episode): the UNIQUE constraint is the guard, inserts are
-- INSERT OR IGNORE.
CREATE TABLE episodes (
    id                    INTEGER PRIMARY KEY,
    cell_pk               INTEGER NOT NULL REFERENCES cells(pk),
    episode               INTEGER NOT NULL,
    outcome               TEXT    NOT NULL CHECK (outcome IN ('success', 'task_failure')),
    steps                 INTEGER NOT NULL,
    wall_time_s           REAL    NOT NULL,
    job_id                INTEGER NOT NULL,
    lease_id              INTEGER NOT NULL,
    worker_id             TEXT    NOT NULL,
    scene_pack            TEXT    NOT NULL,
    mujoco_version        TEXT    NOT NULL,
    backbone              TEXT    NOT NULL,
    calibrator            TEXT    NOT NULL,
    calibrator_checkpoint TEXT    NOT NULL,
    metrics               TEXT    NOT NULL,  -- JSON object
    recorded_at           INTEGER NOT NULL,
    UNIQUE (cell_pk, episode)
);

-- Infrastructure errors are attempts, not outcomes: logged once per (lease, episode), never
-- counted as task failures; the episode stays unrecorded and runs again.
CREATE TABLE infra_errors (
    id                    INTEGER PRIMARY KEY,
    cell_pk               INTEGER NOT NULL REFERENCES cells(pk),
    episode               INTEGER NOT NULL,
    reason                TEXT    NOT NULL,
    steps                 INTEGER NOT NULL,
    wall_time_s           REAL    NOT NULL,
    job_id                INTEGER NOT NULL,
    lease_id              INTEGER NOT NULL,
    worker_id             TEXT    NOT NULL,
    scene_pack            TEXT    NOT NULL,
    mujoco_version        TEXT    NOT NULL,
    backbone              TEXT    NOT NULL,
    calibrator            TEXT    NOT NULL,
    calibrator_checkpoint TEXT    NOT NULL,
    metrics               TEXT    NOT NULL,
    recorded_at           INTEGER NOT NULL,
    UNIQUE (lease_id, episode)
);
CREATE INDEX infra_errors_by_cell ON infra_errors(cell_pk, episode);
