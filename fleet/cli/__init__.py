"""The `fleet` command line: one dispatch table, one module per command."""
