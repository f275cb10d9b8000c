"""One module per ``testbed`` command; see :mod:`testbed.cli` for the protocol."""
