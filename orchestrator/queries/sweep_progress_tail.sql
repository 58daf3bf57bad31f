,
sweep_jobs AS (
    SELECT j.state FROM sweep_cells x JOIN jobs j ON j.cell_pk = x.cell_pk, s
    WHERE x.sweep_id = ?1 AND j.first_episode < s.e
),
job_counts AS (
    SELECT COUNT(*) AS total,
           COALESCE(SUM(state = 'queued'), 0) AS queued,
           COALESCE(SUM(state = 'leased'), 0) AS leased,
           COALESCE(SUM(state = 'done'), 0) AS done,
           COALESCE(SUM(state = 'failed'), 0) AS failed
    FROM sweep_jobs
),
part_counts AS (
    SELECT COALESCE(SUM(n), 0) AS n, COALESCE(SUM(successes), 0) AS successes, COALESCE(SUM(infra), 0) AS infra
    FROM parts
)
SELECT total, queued, leased, done, failed, n, successes, infra FROM job_counts, part_counts
