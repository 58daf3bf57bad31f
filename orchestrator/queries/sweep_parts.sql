-- Per-cell counts of sweep ?1's episodes of each cell: [0, e) where e is the sweep's episode
-- count, or where its stopping rule stopped the cell. A cell whose planned episodes are at most
-- e is read from the cell's counters (one row per cell). A cell shared with a sweep that asked
-- for more episodes, or stopped early, is read from its jobs' counters, and a job that straddles
-- e from the episode rows.
WITH s AS (SELECT episodes AS e FROM sweeps WHERE id = ?1),
sc AS (
    SELECT c.pk, c.planned, c.recorded, c.successes, c.infra_errors,
           COALESCE(x.stopped_n, s.e) AS e, x.stopped_n
    FROM sweep_cells x JOIN cells c ON c.pk = x.cell_pk, s
    WHERE x.sweep_id = ?1
),
long_jobs AS (
    SELECT j.*, sc.e AS e FROM sc JOIN jobs j ON j.cell_pk = sc.pk
    WHERE sc.planned > sc.e AND j.first_episode < sc.e
),
parts AS (
    SELECT sc.pk AS cell_pk, sc.recorded AS n, sc.successes AS successes, sc.infra_errors AS infra
    FROM sc WHERE sc.planned <= sc.e
    UNION ALL
    SELECT cell_pk, recorded, successes, infra_errors
    FROM long_jobs WHERE first_episode + episode_count <= e
    UNION ALL
    SELECT lj.cell_pk,
        (SELECT COUNT(*) FROM episodes x
         WHERE x.cell_pk = lj.cell_pk AND x.episode >= lj.first_episode AND x.episode < lj.e),
        (SELECT COUNT(*) FROM episodes x
         WHERE x.cell_pk = lj.cell_pk AND x.episode >= lj.first_episode AND x.episode < lj.e
           AND x.outcome = 'success'),
        (SELECT COUNT(*) FROM infra_errors x
         WHERE x.cell_pk = lj.cell_pk AND x.episode >= lj.first_episode AND x.episode < lj.e)
    FROM long_jobs lj WHERE lj.first_episode + lj.episode_count > lj.e
)
