-- The open memberships, in sweeps whose `episodes` is a stopping rule, of the cells ?1 (JSON
-- array of pks), plus, for each of those cells that is fault-free, the open memberships of its
-- faulted siblings in the same sweeps (their looks compare with it): sweep, cell, the rule (JSON),
-- the last look, and its twin's pk (NULL for fault-free cells and cells without one). Fault-free cells first, so a twin's stop is known before its siblings look.
WITH touched AS (SELECT DISTINCT value AS pk FROM json_each(?1)),
open AS (
    SELECT x.sweep_id, x.cell_pk FROM touched t JOIN sweep_cells x ON x.cell_pk = t.pk
    WHERE x.stopped_n IS NULL
    UNION
    SELECT y.sweep_id, y.cell_pk
    FROM touched t
    JOIN cells f ON f.pk = t.pk AND f.fault_kind = 'none'
    JOIN cells c ON c.task = f.task AND c.backbone = f.backbone AND c.calibrator = f.calibrator
        AND c.fault_kind != 'none' AND c.scene_pack IS f.scene_pack
    JOIN sweep_cells xf ON xf.cell_pk = f.pk
    JOIN sweep_cells y ON y.sweep_id = xf.sweep_id AND y.cell_pk = c.pk AND y.stopped_n IS NULL
)
SELECT o.sweep_id, o.cell_pk, json_extract(s.spec, '$.episodes'), x.looked_n,
       (SELECT t.pk FROM cells t JOIN sweep_cells xt ON xt.cell_pk = t.pk AND xt.sweep_id = o.sweep_id
        WHERE c.fault_kind != 'none' AND t.task = c.task AND t.backbone = c.backbone
          AND t.calibrator = c.calibrator AND t.fault_kind = 'none' AND t.scene_pack IS c.scene_pack
        LIMIT 1)
FROM open o
JOIN sweeps s ON s.id = o.sweep_id AND json_type(s.spec, '$.episodes') = 'object'
JOIN sweep_cells x ON x.sweep_id = o.sweep_id AND x.cell_pk = o.cell_pk
JOIN cells c ON c.pk = o.cell_pk
ORDER BY c.fault_kind != 'none', o.sweep_id, o.cell_pk
