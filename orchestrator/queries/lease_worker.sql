-- The worker holding (or last holding) lease ?1.
SELECT worker_id FROM leases WHERE id = ?1
