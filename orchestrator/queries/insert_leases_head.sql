-- Many leases in one statement: the scheduler appends one
-- `(job_id, worker_id, granted_mask, 'active', created_at, expires_at)` group per job.
INSERT INTO leases (job_id, worker_id, granted_mask, state, created_at, expires_at) VALUES
