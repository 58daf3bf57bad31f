UPDATE leases SET reported_mask = reported_mask | ?2 WHERE id = ?1
RETURNING reported_mask, granted_mask, state, job_id
