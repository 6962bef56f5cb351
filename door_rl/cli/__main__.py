"""`python -m door_rl.cli`: the `door-rl` command.

Layer: cli (the top: wires every layer together, each imported inside its subcommand).
"""

import sys

from door_rl.cli.app import main

if __name__ == "__main__":  # not when a tool walks the package and imports every module
    sys.exit(main())
