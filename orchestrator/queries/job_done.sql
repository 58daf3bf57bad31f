-- Every episode of the job is recorded: it is done whoever holds it.
UPDATE jobs SET state = 'done' WHERE id = ?1
