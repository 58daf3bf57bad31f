-- Successful fault-free episodes of sweep ?1 (within its episode count) with their metrics: what
-- the usage-weighted sensitivity averages over.
SELECT c.backbone, c.calibrator, e.metrics
FROM episodes e JOIN cells c ON c.pk = e.cell_pk
WHERE e.cell_pk IN (SELECT cell_pk FROM sweep_cells WHERE sweep_id = ?1)
  AND c.fault_kind = 'none'
  AND e.outcome = 'success'
  AND e.episode < (SELECT episodes FROM sweeps WHERE id = ?1)
ORDER BY c.backbone, c.calibrator, e.id
