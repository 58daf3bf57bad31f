UPDATE cells SET recorded = recorded + ?2, successes = successes + ?3, infra_errors = infra_errors + ?4
WHERE pk = ?1
