"""One module per ``warpskin`` subcommand: ``register(subparsers)`` adds its parser and sets ``func``."""
