"""``clutch_ros replay BAG``: republish a bag on the ROS graph, or replay its states against a controller.

The arguments and the offline comparison (``--against``) are in
:mod:`clutch_ros.analysis.replay`; republishing is :func:`clutch_ros.ros.player.play`.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence

from clutch_ros.analysis.replay import against, parser
from clutch_ros.bag import BagError, BagReader
from clutch_ros.ros.player import play

__all__ = ["main"]


def _republish(args: argparse.Namespace) -> int:
    if not (args.rate > 0 and math.isfinite(args.rate)):
        print(f"clutch_ros replay: --rate must be positive, got {args.rate}", file=sys.stderr)
        return 2
    remap: dict[str, str] = {}
    for rule in args.remap:
        source, sep, target = rule.partition(":=")
        if not sep or not source or not target:
            print(f"clutch_ros replay: --remap {rule!r} is not FROM:=TO", file=sys.stderr)
            return 2
        remap[source] = target
    try:
        reader = BagReader(args.bag)
    except BagError as exc:
        print(f"clutch_ros replay: {exc}", file=sys.stderr)
        return 1
    present = {name for name, info in reader.topics().items() if info.message_count}
    selected = set(args.topics) if args.topics else set(present)
    unknown = sorted((selected | set(args.exclude) | set(remap)) - set(reader.topics()))
    if unknown:
        print(f"clutch_ros replay: {args.bag} has no topic {', '.join(unknown)} "
              f"(it has {', '.join(sorted(present))})", file=sys.stderr)
        return 1
    selected -= set(args.exclude)
    if args.clock > 0:
        selected.discard("/clock")
    if not selected & present:
        print(f"clutch_ros replay: nothing to replay from {args.bag}", file=sys.stderr)
        return 1
    if reader.truncated:
        print(f"clutch_ros replay: {args.bag} is truncated ({reader.problem}); replaying what it holds",
              file=sys.stderr)

    return play(reader, str(args.bag), topics=sorted(selected & present), remap=remap, clock_hz=args.clock,
                rate=args.rate, timing=args.timing, loop=args.loop, wait_for_subscribers=args.wait_for_subscribers)


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    if args.against:
        return against(args)
    return _republish(args)


if __name__ == "__main__":
    sys.exit(main())
