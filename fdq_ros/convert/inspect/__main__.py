"""`python -m fdq_ros.convert.inspect`: the same as the fdq-inspect entry point."""

import sys

from fdq_ros.convert.inspect.cli import main

if __name__ == "__main__":  # imported, not run (a walk over the package's modules): nothing happens
    sys.exit(main())
