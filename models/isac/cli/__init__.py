"""The ``isac`` console script, one module per group of subcommands."""
