"""``python -m granflow``: the command line."""

from granflow.cli import main

raise SystemExit(main())
