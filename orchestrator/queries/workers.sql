SELECT w.id, w.first_seen, w.last_seen,
       (SELECT COUNT(*) FROM leases l WHERE l.worker_id = w.id AND l.state = 'active'),
       w.episodes_recorded, w.infra_errors, w.info, w.left_at
FROM workers w ORDER BY w.last_seen DESC, w.id
