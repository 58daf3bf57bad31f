UPDATE leases SET state = 'done'
WHERE state = 'active' AND job_id IN (SELECT value FROM json_each(?1))
