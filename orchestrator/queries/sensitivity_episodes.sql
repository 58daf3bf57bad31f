-- Successful fault-free episodes of sweep ?1 (within its episode count) with their metrics: what
-- the usage-weighted sensitivity averages over.
SELECT c.backbone, c.calibrator, e.metrics
FROM episodes e JOIN cells c ON c.pk = e.cell_pk
JOIN sweep_cells x ON x.cell_pk = e.cell_pk AND x.sweep_id = ?1
WHERE c.fault_kind = 'none'
  AND e.outcome = 'success'
  AND e.episode < COALESCE(x.stopped_n, (SELECT episodes FROM sweeps WHERE id = ?1))
ORDER BY c.backbone, c.calibrator, e.id
