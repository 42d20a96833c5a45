"""``python -m arm_testbed.experiments.bench --child OUT.json -- ARGV``: the measured child
process of the memory and sweep rows (:mod:`arm_testbed.experiments.bench.child`)."""

import sys

from arm_testbed.experiments.bench import child

if len(sys.argv) >= 4 and sys.argv[1] == "--child" and sys.argv[3] == "--":
    sys.exit(child.main(sys.argv[2], sys.argv[4:]))
sys.exit("usage: python -m arm_testbed.experiments.bench --child OUT.json -- ARGS")
