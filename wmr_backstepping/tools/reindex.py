"""
Repair a killed recording: ``bag_reindex BAG``.

What ``ros2 bag reindex`` does for rosbag2 users, for the MCAP bags of the ``recorder``
(and of ``ros2 bag record -s mcap``): a recording stopped by SIGKILL, a crash or a power
cut has MCAP files without summary or footer and no ``metadata.yaml``, which only this
package's tolerant reader opens. Each such file is rewritten with its summary, indexes
and footer, keeping every complete message and dropping only the cut tail, and
``metadata.yaml`` is written as rosbag2 writes it; complete files are left untouched.
Afterwards ``rosbags``, ``ros2 bag``, Foxglove and ``analyze`` read the bag. A file whose
content is damaged (not merely cut short) is refused and nothing is changed.
"""

import argparse
import sys
from typing import List, Optional

from wmr_backstepping.bag.repair import reindex_bag, UnrepairableBagError
from wmr_backstepping.bag.schema import BagError

#: Exit status of a path that is not a bag folder of MCAP files.
EXIT_BAD_PATH = 2

#: Exit status of a bag damaged in a way a re-index cannot repair (left unchanged).
EXIT_UNREPAIRABLE = 1


def main(args: Optional[List[str]] = None) -> int:
    """
    Run the command line.

    :param args: arguments (``sys.argv[1:]`` when None)
    :returns: 0 when repaired (or already complete), 1 when the bag's content is damaged
        (unchanged), 2 for a path that is not a bag folder
    """
    parser = argparse.ArgumentParser(prog='bag_reindex', description=__doc__.split('\n\n')[0])
    parser.add_argument('bag', help='bag folder (rosbag2 MCAP storage)')
    options = parser.parse_args(args)
    try:
        report = reindex_bag(options.bag)
    except UnrepairableBagError as exc:
        print('bag_reindex: error: {}'.format(exc), file=sys.stderr)
        return EXIT_UNREPAIRABLE
    except (BagError, OSError) as exc:
        print('bag_reindex: error: {}'.format(exc), file=sys.stderr)
        return EXIT_BAD_PATH
    for item in report.files:
        if not item.rewritten:
            state = 'complete, left as it is'
        elif item.damage:
            damage = item.damage[len(item.name) + 2:] if item.damage.startswith(
                item.name + ': ') else item.damage
            state = 'rewritten, it {}'.format(damage)
        else:
            state = 'rewritten (it had no summary)'
        print('{}: {} messages: {}'.format(item.name, item.message_count, state))
    print('wrote {}: {} messages on {} topics in {} file(s)'.format(
        report.path / 'metadata.yaml', report.message_count,
        len(report.metadata['topics_with_message_count']), len(report.files)))
    return 0


if __name__ == '__main__':
    sys.exit(main())
