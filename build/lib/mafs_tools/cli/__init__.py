"""The ``mafs`` command: a click group with one module per subcommand."""
