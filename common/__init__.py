"""What every role shares: board layouts and geometry, the ball-on-plate model,
the role interfaces, the wire messages, their codec, key names, transport and
metrics, configs, dataset shards, policy model files and episode recordings."""
