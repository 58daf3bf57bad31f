,
-- A stopped cell's queued jobs are no longer the sweep's: nothing hands them out for it.
sweep_jobs AS (
    SELECT j.state FROM sc JOIN jobs j ON j.cell_pk = sc.pk
    WHERE j.first_episode < sc.e AND (sc.stopped_n IS NULL OR j.state != 'queued')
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
),
planned AS (SELECT COALESCE(SUM(e), 0) AS total FROM sc)
SELECT job_counts.total, queued, leased, done, failed, n, successes, infra, planned.total
FROM job_counts, part_counts, planned
