UPDATE cells SET planned = MAX(planned, ?2) WHERE pk = ?1
