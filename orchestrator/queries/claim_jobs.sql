-- One guarded statement: queued jobs that some running sweep needs (the sweep's episode range
-- reaches the job and its stopping rule has not stopped the cell), whose retry backoff has passed (?3: now), whose backbone is not paused,
-- optionally only of the worker's backbones (?2: JSON array, '[]' = any) and only of cells
-- addressed with one of the worker's scene packs or `unknown-pack` (?4: JSON array, '[]' = any),
-- earliest episodes first across all cells.
UPDATE jobs SET state = 'leased'
WHERE id IN (
    SELECT j.id FROM jobs j
    WHERE j.state = 'queued'
      AND j.not_before_ms <= ?3
      AND EXISTS (
          SELECT 1 FROM sweep_cells sc JOIN sweeps s ON s.id = sc.sweep_id
          WHERE sc.cell_pk = j.cell_pk AND s.state = 'running' AND s.episodes > j.first_episode
            AND sc.stopped_n IS NULL)
      AND (?2 = '[]' OR EXISTS (
          SELECT 1 FROM cells c
          WHERE c.pk = j.cell_pk AND c.backbone IN (SELECT value FROM json_each(?2))))
      AND (?4 = '[]' OR EXISTS (
          SELECT 1 FROM cells c
          WHERE c.pk = j.cell_pk
            AND (c.scene_pack = 'unknown-pack' OR c.scene_pack IN (SELECT value FROM json_each(?4)))))
      AND NOT EXISTS (
          SELECT 1 FROM cells c JOIN backbone_health h ON h.backbone = c.backbone
          WHERE c.pk = j.cell_pk AND h.paused_at IS NOT NULL)
    ORDER BY j.first_episode, j.id
    LIMIT ?1)
RETURNING id, cell_pk, first_episode, episode_count, done_mask
