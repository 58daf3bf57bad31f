INSERT INTO workers (id, first_seen, last_seen, episodes_recorded, infra_errors) VALUES (?1, ?2, ?2, ?3, ?4)
ON CONFLICT (id) DO UPDATE SET last_seen = MAX(last_seen, excluded.last_seen),
    episodes_recorded = episodes_recorded + excluded.episodes_recorded,
    infra_errors = infra_errors + excluded.infra_errors
