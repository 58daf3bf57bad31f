-- Many cells' counters in one statement: one `(pk, newly recorded, successes, infra errors)`
-- group per cell, then the tail.
UPDATE cells
SET recorded = cells.recorded + d.column2,
    successes = cells.successes + d.column3,
    infra_errors = cells.infra_errors + d.column4
FROM (VALUES
