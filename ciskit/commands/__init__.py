"""One module per ``ciskit`` subcommand; each has ``register(subparsers)``."""
