-- In the launch transaction that made their jobs: the cells ?1 (JSON array of pks) have jobs for
-- episodes [0, ?2).
UPDATE cells SET planned = MAX(planned, ?2)
WHERE pk IN (SELECT value FROM json_each(?1))
