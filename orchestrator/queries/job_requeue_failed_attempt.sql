-- The job's lease ended or lapsed with episodes left: back to the queue, or 'failed' once it has
-- used its attempts (?2). A re-queued job waits ?4 × 2^(failed attempts so far) ms from ?3 (now),
-- at most ?5 ms (?4 = 0: no wait). SET expressions see the old `failed_attempts`.
UPDATE jobs
SET failed_attempts = failed_attempts + 1,
    state = CASE WHEN failed_attempts + 1 >= ?2 THEN 'failed' ELSE 'queued' END,
    not_before_ms = ?3 + MIN(?5, ?4 << MIN(failed_attempts, 30))
WHERE id = ?1 AND state = 'leased'
