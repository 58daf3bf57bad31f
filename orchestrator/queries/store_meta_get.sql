SELECT value FROM store_meta WHERE key = ?1
