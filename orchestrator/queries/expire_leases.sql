UPDATE leases SET state = 'expired' WHERE state = 'active' AND expires_at <= ?1
RETURNING id, job_id
