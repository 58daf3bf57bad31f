SELECT
    (SELECT COUNT(*) FROM sj),
    (SELECT COUNT(*) FROM sj WHERE state = 'queued'),
    (SELECT COUNT(*) FROM sj WHERE state = 'leased'),
    (SELECT COUNT(*) FROM sj WHERE state = 'done'),
    (SELECT COUNT(*) FROM sj WHERE state = 'failed'),
    COALESCE(SUM(n), 0), COALESCE(SUM(successes), 0), COALESCE(SUM(infra), 0)
FROM parts
