"""``python -m peduncle.cli``: the same as the `peduncle` command."""

import sys

from . import main

if __name__ == "__main__":
    sys.exit(main())
