-- ?1: JSON array of cell pks. With each cell, its backbone's `[backbone.NAME]` table (JSON, or
-- NULL) from the newest running sweep that contains the cell and has one: where the worker
-- reaches the policy. (Tables of one cell differ at most in url, timeout and API key, which
-- are not part of the cell's content address.) Then what to record, as a RecordRequest (JSON, or
-- NULL), from the newest running sweep containing the cell that records (?2: the default stride).
SELECT c.pk, c.id, c.description,
       (SELECT json_extract(s.spec, '$.backbone."' || c.backbone || '"')
        FROM sweep_cells sc JOIN sweeps s ON s.id = sc.sweep_id
        WHERE sc.cell_pk = c.pk AND s.state = 'running'
          AND json_extract(s.spec, '$.backbone."' || c.backbone || '"') IS NOT NULL
        ORDER BY s.id DESC LIMIT 1),
       (SELECT json_object('policy', json_extract(s.spec, '$.record'),
                           'stride', COALESCE(json_extract(s.spec, '$.record_stride'), ?2))
        FROM sweep_cells sc JOIN sweeps s ON s.id = sc.sweep_id
        WHERE sc.cell_pk = c.pk AND s.state = 'running'
          AND COALESCE(json_extract(s.spec, '$.record'), 'none') != 'none'
        ORDER BY s.id DESC LIMIT 1)
FROM cells c WHERE c.pk IN (SELECT value FROM json_each(?1))
