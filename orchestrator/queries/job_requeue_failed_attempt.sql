-- The job's lease ended or lapsed with episodes left: back to the queue, or 'failed' once it has
-- used its attempts (?2).
UPDATE jobs
SET failed_attempts = failed_attempts + 1,
    state = CASE WHEN failed_attempts + 1 >= ?2 THEN 'failed' ELSE 'queued' END
WHERE id = ?1 AND state = 'leased'
