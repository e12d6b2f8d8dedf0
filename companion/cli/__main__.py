"""``python -m companion.cli``: the ``skylane`` script (the tests and tools run it so)."""

import sys

from companion.cli import main

if __name__ == "__main__":  # pragma: no cover - exercised through subprocess tests
    sys.exit(main())
