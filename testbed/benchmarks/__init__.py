"""One module per ``testbed bench NAME``.

A benchmark module exposes ``NAME``, ``HELP``, optionally ``add_arguments(parser)``, and
``run(args) -> dict[str, float | int]``: figures measured side by side in one run, flat, under
the names its issue gives. The bench command prints them and writes them with ``--json``.
"""
