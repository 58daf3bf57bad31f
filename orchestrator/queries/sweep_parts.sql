-- Per-cell counts of sweep ?1's episodes [0, sweeps.episodes). A cell whose planned episodes are
-- exactly the sweep's is read from the cell's counters (one row per cell). A cell shared with a
-- sweep that asked for more episodes is read from its jobs' counters, and a job that straddles
-- this sweep's episode count from the episode rows.
WITH s AS (SELECT episodes AS e FROM sweeps WHERE id = ?1),
sc AS (
    SELECT c.pk, c.planned, c.recorded, c.successes, c.infra_errors
    FROM sweep_cells x JOIN cells c ON c.pk = x.cell_pk
    WHERE x.sweep_id = ?1
),
long_jobs AS (
    SELECT j.* FROM sc JOIN jobs j ON j.cell_pk = sc.pk, s
    WHERE sc.planned > s.e AND j.first_episode < s.e
),
parts AS (
    SELECT sc.pk AS cell_pk, sc.recorded AS n, sc.successes AS successes, sc.infra_errors AS infra
    FROM sc, s WHERE sc.planned <= s.e
    UNION ALL
    SELECT cell_pk, recorded, successes, infra_errors
    FROM long_jobs, s WHERE first_episode + episode_count <= s.e
    UNION ALL
    SELECT lj.cell_pk,
        (SELECT COUNT(*) FROM episodes x
         WHERE x.cell_pk = lj.cell_pk AND x.episode >= lj.first_episode AND x.episode < s.e),
        (SELECT COUNT(*) FROM episodes x
         WHERE x.cell_pk = lj.cell_pk AND x.episode >= lj.first_episode AND x.episode < s.e
           AND x.outcome = 'success'),
        (SELECT COUNT(*) FROM infra_errors x
         WHERE x.cell_pk = lj.cell_pk AND x.episode >= lj.first_episode AND x.episode < s.e)
    FROM long_jobs lj, s WHERE lj.first_episode + lj.episode_count > s.e
)
