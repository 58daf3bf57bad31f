-- Many jobs' counters in one statement: the scheduler appends one
-- `(id, done bits, newly recorded, successes, infra errors)` group per job, then the tail.
UPDATE jobs
SET done_mask = jobs.done_mask | d.column2,
    recorded = jobs.recorded + d.column3,
    successes = jobs.successes + d.column4,
    infra_errors = jobs.infra_errors + d.column5
FROM (VALUES
