-- Retry backoff and failing-backbone pauses (issue 6). Times are Unix ms (orchestrator clock).

-- A job re-queued after an attempt that ended in infrastructure errors is not handed out before
-- this time: base × 2^(failed attempts − 1), capped (SchedulerConfig). 0 = at once.
ALTER TABLE jobs ADD COLUMN not_before_ms INTEGER NOT NULL DEFAULT 0;

-- One row per backbone name that has reported an infrastructure error. Deployment-wide, like the
-- cells (a cell is shared by every sweep that contains it). `consecutive_failures` counts
-- infrastructure errors since the backbone's last success or task failure; when it reaches
-- SchedulerConfig::pause_after, `paused_at` is set and claims skip the backbone's cells until
-- `resume` of a sweep that uses it clears the row. While paused the row does not change.
CREATE TABLE backbone_health (
    backbone             TEXT    PRIMARY KEY,
    consecutive_failures INTEGER NOT NULL DEFAULT 0,
    last_reason          TEXT,
    last_failure_at      INTEGER,
    paused_at            INTEGER
) WITHOUT ROWID;
