-- `resume`: failed jobs of the sweep get a fresh set of attempts, and its queued jobs waiting out
-- a retry backoff may run at once.
UPDATE jobs SET state = 'queued', failed_attempts = 0, not_before_ms = 0
WHERE state IN ('failed', 'queued')
  AND cell_pk IN (SELECT cell_pk FROM sweep_cells WHERE sweep_id = ?1)
  AND first_episode < (SELECT episodes FROM sweeps WHERE id = ?1)
