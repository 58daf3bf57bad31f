-- Jobs (?1: JSON array of ids) whose every episode is recorded: done whoever holds them, and
-- their active leases end.
UPDATE jobs SET state = 'done' WHERE id IN (SELECT value FROM json_each(?1))
