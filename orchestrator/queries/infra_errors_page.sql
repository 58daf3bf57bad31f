-- Infrastructure errors of sweep ?1, filtered (NULL = any; level and release_at as in
-- episodes_page.sql), after id ?11, at most ?12.
SELECT e.id, c.id, c.task, c.fault, c.backbone, c.calibrator, e.episode, 'infra_error', e.reason, e.steps,
       e.wall_time_s, e.worker_id, e.lease_id, e.scene_pack, e.mujoco_version, e.backbone,
       e.calibrator, e.calibrator_checkpoint, e.metrics, e.recorded_at, '[]'
FROM infra_errors e JOIN cells c ON c.pk = e.cell_pk
JOIN sweep_cells x ON x.cell_pk = e.cell_pk AND x.sweep_id = ?1
WHERE e.episode < COALESCE(x.stopped_n, (SELECT episodes FROM sweeps WHERE id = ?1))
  AND ?2 = 'infra_error'
  AND (?3 IS NULL OR c.suite = ?3)
  AND (?4 IS NULL OR c.task = ?4)
  AND (?5 IS NULL OR c.fault_kind = ?5)
  AND (?6 IS NULL OR c.joint = ?6)
  AND (?7 IS NULL OR c.backbone = ?7)
  AND (?8 IS NULL OR c.calibrator = ?8)
  AND (?9 IS NULL OR c.id = ?9)
  AND (?10 IS NULL OR e.worker_id = ?10)
  AND (?13 = 0 OR c.level IS ?14)
  AND (?15 = 0 OR c.release_at IS ?16)
  AND e.id > ?11
ORDER BY e.id
LIMIT ?12
