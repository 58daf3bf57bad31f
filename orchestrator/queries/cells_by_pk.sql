-- ?1: JSON array of cell pks. With each cell, its backbone's `[backbone.NAME]` table (JSON, or
-- NULL) from the newest running sweep that contains the cell and has one: where the worker
-- reaches the policy. (Tables of one cell differ at most in url, timeout and API key, which
-- are not part of the cell's content address.)
SELECT c.pk, c.id, c.description,
       (SELECT json_extract(s.spec, '$.backbone."' || c.backbone || '"')
        FROM sweep_cells sc JOIN sweeps s ON s.id = sc.sweep_id
        WHERE sc.cell_pk = c.pk AND s.state = 'running'
          AND json_extract(s.spec, '$.backbone."' || c.backbone || '"') IS NOT NULL
        ORDER BY s.id DESC LIMIT 1)
FROM cells c WHERE c.pk IN (SELECT value FROM json_each(?1))
