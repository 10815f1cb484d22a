"""One module per `deco` subcommand, each registered in setup.py's ``deco.commands``
entry points and exposing ``register(subparsers)``."""
