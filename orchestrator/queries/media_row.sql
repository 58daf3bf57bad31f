-- One stored piece of media by address: kind and size.
SELECT kind, bytes FROM media WHERE sha256 = ?1
