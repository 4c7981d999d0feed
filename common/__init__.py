"""What every role shares: board layouts and geometry, the ball-on-plate model,
message schemas and codec, key names, transport and config."""
