-- What the cell with address ?1 runs: task, fault, backbone, calibrator, and whether its episode ?2
-- is stored.
SELECT c.task, c.fault, c.backbone, c.calibrator,
       EXISTS (SELECT 1 FROM episodes e WHERE e.cell_pk = c.pk AND e.episode = ?2)
FROM cells c WHERE c.id = ?1
