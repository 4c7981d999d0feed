"""One module per ``labyrinth`` subcommand; each exposes ``register(subparsers)``."""
