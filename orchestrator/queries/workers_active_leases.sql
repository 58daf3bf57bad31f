-- What every worker runs now: its active leases with their cells.
SELECT l.worker_id, l.id, c.task, c.fault, c.backbone, c.calibrator, l.granted_mask,
       l.reported_mask, l.expires_at
FROM leases l JOIN jobs j ON j.id = l.job_id JOIN cells c ON c.pk = j.cell_pk
WHERE l.state = 'active'
ORDER BY l.worker_id, l.id
