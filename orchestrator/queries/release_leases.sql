-- ?2: JSON array of lease ids; '[]' releases all of the worker's active leases.
UPDATE leases SET state = 'released'
WHERE worker_id = ?1 AND state = 'active'
  AND (?2 = '[]' OR id IN (SELECT value FROM json_each(?2)))
RETURNING id, job_id
