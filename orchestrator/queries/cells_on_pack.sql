-- Cells addressed with the scene pack hash ?1 (the whole pack's, as launches before issue 19 made
-- them), to be re-addressed with their tasks' own hashes.
SELECT pk, description FROM cells WHERE scene_pack = ?1 ORDER BY pk
