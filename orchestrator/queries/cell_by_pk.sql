SELECT id, description FROM cells WHERE pk = ?1
