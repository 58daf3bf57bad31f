-- Per-cell counts of sweep ?1's episodes [0, sweeps.episodes): read from job counters, except for a
-- job that straddles the sweep's episode count (only when sweeps with different episode counts
-- share a cell), which is counted from the episode rows.
WITH s AS (SELECT episodes AS e FROM sweeps WHERE id = ?1),
sj AS (
    SELECT j.* FROM sweep_cells sc JOIN jobs j ON j.cell_pk = sc.cell_pk, s
    WHERE sc.sweep_id = ?1 AND j.first_episode < s.e
),
parts AS (
    SELECT sj.cell_pk, sj.recorded AS n, sj.successes AS successes, sj.infra_errors AS infra
    FROM sj, s WHERE sj.first_episode + sj.episode_count <= s.e
    UNION ALL
    SELECT sj.cell_pk,
        (SELECT COUNT(*) FROM episodes x
         WHERE x.cell_pk = sj.cell_pk AND x.episode >= sj.first_episode AND x.episode < s.e),
        (SELECT COUNT(*) FROM episodes x
         WHERE x.cell_pk = sj.cell_pk AND x.episode >= sj.first_episode AND x.episode < s.e
           AND x.outcome = 'success'),
        (SELECT COUNT(*) FROM infra_errors x
         WHERE x.cell_pk = sj.cell_pk AND x.episode >= sj.first_episode AND x.episode < s.e)
    FROM sj, s WHERE sj.first_episode + sj.episode_count > s.e
)
