"""bag_player: re-publishes a bag (issue 5; not built yet)."""
from __future__ import annotations

import sys


def main(argv=None) -> int:
    """Entry point (`ros2 run ftc_ros bag_player`)."""
    args = sys.argv if argv is None else argv
    if any(a in ('-h', '--help') for a in args[1:]):
        print('bag_player: re-publish a bag with the recorded timing (not built yet: issue 5)')
        return 0
    print('bag_player: not built yet (issue 5: replay); nothing was done.', file=sys.stderr)
    return 3


if __name__ == '__main__':
    raise SystemExit(main())
