"""``python -m branchfilter``: the same command line as the ``branchfilter`` script."""

from .cli import main

if __name__ == "__main__":
    raise SystemExit(main())
