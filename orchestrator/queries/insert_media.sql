-- A stored piece of media (?1 sha256, ?2 kind, ?3 bytes, ?4 now); the same bytes twice are one row.
INSERT OR IGNORE INTO media (sha256, kind, bytes, created_at) VALUES (?1, ?2, ?3, ?4)
