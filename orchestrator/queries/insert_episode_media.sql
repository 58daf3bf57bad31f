-- Links media ?4 of kind ?3 to episode ?2 of cell ?1 (?5 frames, ?6 stride), only when the media
-- is stored and of that kind; an episode keeps its first recording.
INSERT OR IGNORE INTO episode_media (cell_pk, episode, kind, sha256, frames, stride)
SELECT ?1, ?2, ?3, ?4, ?5, ?6
WHERE EXISTS (SELECT 1 FROM media WHERE sha256 = ?4 AND kind = ?3)
