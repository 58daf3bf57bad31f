-- Episodes each worker recorded after ?1 (Unix ms, the throughput window).
SELECT worker_id, COUNT(*)
FROM episodes INDEXED BY episodes_by_time
WHERE recorded_at > ?1
GROUP BY worker_id
