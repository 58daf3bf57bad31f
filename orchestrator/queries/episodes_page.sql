-- Recorded episodes of sweep ?1 (each with its recording's media as a JSON array), filtered (NULL = any), after id ?11, at most ?12. Level and
-- release_at filter only when ?13 / ?15 are 1, and then match NULL too (`IS`): lock cells have no
-- level, whole-episode faults no release_at.
SELECT e.id, c.id, c.task, c.fault, c.backbone, c.calibrator, e.episode, e.outcome, NULL, e.steps,
       e.wall_time_s, e.worker_id, e.lease_id, e.scene_pack, e.mujoco_version, e.backbone,
       e.calibrator, e.calibrator_checkpoint, e.metrics, e.recorded_at,
       (SELECT json_group_array(json_object('kind', m.kind, 'sha256', m.sha256, 'bytes', d.bytes,
                                            'frames', m.frames, 'stride', m.stride))
        FROM episode_media m JOIN media d ON d.sha256 = m.sha256
        WHERE m.cell_pk = e.cell_pk AND m.episode = e.episode)
FROM episodes e JOIN cells c ON c.pk = e.cell_pk
JOIN sweep_cells x ON x.cell_pk = e.cell_pk AND x.sweep_id = ?1
WHERE e.episode < COALESCE(x.stopped_n, (SELECT episodes FROM sweeps WHERE id = ?1))
  AND (?2 IS NULL OR e.outcome = ?2)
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
