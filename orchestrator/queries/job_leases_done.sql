UPDATE leases SET state = 'done' WHERE job_id = ?1 AND state = 'active'
