INSERT INTO leases (job_id, worker_id, granted_mask, state, created_at, expires_at)
VALUES (?1, ?2, ?3, 'active', ?4, ?5)
RETURNING id
