DELETE FROM store_meta WHERE key = ?1
