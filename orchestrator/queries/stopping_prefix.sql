-- Cell ?1's recorded episodes below ?2, in order: 1 for a success. The looks use the unbroken
-- prefix from episode 0.
SELECT episode, outcome = 'success' FROM episodes
WHERE cell_pk = ?1 AND episode < ?2
ORDER BY episode
