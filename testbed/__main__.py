"""``python -m testbed``: the ``testbed`` command line."""

from testbed.cli import main

raise SystemExit(main())
