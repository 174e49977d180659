"""The `snake` command: ``main`` in snake_mj.cli.main, shared options in snake_mj.cli.args."""
