SELECT EXISTS (SELECT 1 FROM episodes WHERE cell_pk = ?1 AND episode = ?2)
