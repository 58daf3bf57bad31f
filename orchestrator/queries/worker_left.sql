-- Worker ?1's liveliness token disappeared at ?2 (Unix ms).
UPDATE workers SET left_at = ?2 WHERE id = ?1
