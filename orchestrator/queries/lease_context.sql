SELECT l.job_id, l.worker_id, l.granted_mask, l.state, j.cell_pk, j.first_episode, j.episode_count, c.id,
       c.backbone, c.description
FROM leases l JOIN jobs j ON j.id = l.job_id JOIN cells c ON c.pk = j.cell_pk
WHERE l.id = ?1
