-- Sweep ?1's stopped cells by reason: count, and episodes their stops left unrun (the sweep's
-- episode count minus where each stopped).
SELECT x.stop_reason, COUNT(*), COALESCE(SUM(s.episodes - x.stopped_n), 0)
FROM sweep_cells x JOIN sweeps s ON s.id = x.sweep_id
WHERE x.sweep_id = ?1 AND x.stopped_n IS NOT NULL
GROUP BY x.stop_reason
