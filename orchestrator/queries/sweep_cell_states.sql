-- Every cell of sweep ?1 in address order: id, task, fault, backbone, calibrator, its recorded
-- episodes and successes below the sweep's bound for it (its stop, else the sweep's count), the
-- stopping rule's last look and its stop (schemas::sweep::Stop as JSON, NULL while open).
WITH s AS (SELECT episodes AS e FROM sweeps WHERE id = ?1)
SELECT c.id, c.task, c.fault, c.backbone, c.calibrator,
       (SELECT COUNT(*) FROM episodes x
        WHERE x.cell_pk = c.pk AND x.episode < COALESCE(sc.stopped_n, s.e)),
       (SELECT COUNT(*) FROM episodes x
        WHERE x.cell_pk = c.pk AND x.episode < COALESCE(sc.stopped_n, s.e) AND x.outcome = 'success'),
       sc.looked_n, sc.stop_detail
FROM sweep_cells sc JOIN cells c ON c.pk = sc.cell_pk, s
WHERE sc.sweep_id = ?1
ORDER BY c.id
