"""``python -m granflow``: the command line (:func:`granflow.cli.main`)."""

from granflow.cli import entry

if __name__ == "__main__":
    entry()
