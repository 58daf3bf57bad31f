SELECT
    (SELECT COUNT(*) FROM sweeps WHERE state = 'running'),
    (SELECT COUNT(*) FROM sweeps WHERE state = 'paused'),
    (SELECT COUNT(*) FROM sweeps WHERE state = 'cancelled'),
    (SELECT COUNT(*) FROM jobs WHERE state = 'queued'),
    (SELECT COUNT(*) FROM jobs WHERE state = 'leased'),
    (SELECT COUNT(*) FROM jobs WHERE state = 'done'),
    (SELECT COUNT(*) FROM jobs WHERE state = 'failed'),
    (SELECT COUNT(*) FROM leases WHERE state = 'active'),
    (SELECT COUNT(*) FROM workers),
    (SELECT COUNT(*) FROM episodes),
    (SELECT COUNT(*) FROM episodes WHERE outcome = 'success'),
    (SELECT COUNT(*) FROM infra_errors),
    (SELECT COUNT(*) FROM cells)
