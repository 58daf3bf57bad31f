INSERT INTO workers (id, first_seen, last_seen) VALUES (?1, ?2, ?2)
ON CONFLICT (id) DO UPDATE SET last_seen = MAX(last_seen, excluded.last_seen)
