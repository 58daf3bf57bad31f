) AS d
WHERE leases.id = d.column1
RETURNING leases.id, leases.reported_mask, leases.granted_mask, leases.state, leases.job_id
