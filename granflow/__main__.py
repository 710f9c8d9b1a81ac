"""``python -m granflow``: the command line (:func:`granflow.cli.main`)."""

from granflow.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
