-- The recording of episode ?2 of the cell with address ?1: (kind, sha256, bytes, frames, stride).
SELECT m.kind, m.sha256, d.bytes, m.frames, m.stride
FROM episode_media m JOIN cells c ON c.pk = m.cell_pk JOIN media d ON d.sha256 = m.sha256
WHERE c.id = ?1 AND m.episode = ?2
ORDER BY m.kind
