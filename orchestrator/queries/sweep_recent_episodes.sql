-- Episodes of sweep ?1 recorded after ?2 (Unix ms, the throughput window). Reads the window's rows
-- through episodes_by_time, not every episode of the sweep.
SELECT COUNT(*)
FROM episodes e INDEXED BY episodes_by_time
JOIN sweep_cells x ON x.cell_pk = e.cell_pk AND x.sweep_id = ?1
WHERE e.recorded_at > ?2
  AND e.episode < COALESCE(x.stopped_n, (SELECT episodes FROM sweeps WHERE id = ?1))
