"""`python -m door_rl.perception.protocol ...`: the protocol's command line (`cli.main`).

Layer: perception (may import door_rl.io, door_rl.robot, door_rl.validation).
"""

from door_rl.perception.protocol.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
