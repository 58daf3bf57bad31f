-- Many leases' reported episodes in one statement: one `(lease id, reported bits)` group per
-- lease, then the tail.
UPDATE leases SET reported_mask = leases.reported_mask | d.column2
FROM (VALUES
