"""Files on disk: dataset shards, the offline states file, policy model files, episode recordings, mixture
policies and their region maps. Each module writes through common.frames (checksummed, atomic) and reads
without running code; a broken file is refused with a message that names the fix."""
