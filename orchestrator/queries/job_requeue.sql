UPDATE jobs SET state = 'queued' WHERE id = ?1 AND state = 'leased'
