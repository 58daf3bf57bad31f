-- `resume`: failed jobs of the sweep get a fresh set of attempts.
UPDATE jobs SET state = 'queued', failed_attempts = 0
WHERE state = 'failed'
  AND cell_pk IN (SELECT cell_pk FROM sweep_cells WHERE sweep_id = ?1)
  AND first_episode < (SELECT episodes FROM sweeps WHERE id = ?1)
