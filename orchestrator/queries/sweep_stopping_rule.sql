-- Sweep ?1's stopping rule (JSON), NULL when its `episodes` is a plain count.
SELECT CASE WHEN json_type(spec, '$.episodes') = 'object' THEN json_extract(spec, '$.episodes') END
FROM sweeps WHERE id = ?1
