"""``python -m ggpt.train`` (and ``torchrun --nproc_per_node K -m ggpt.train``)."""

import sys

from ggpt.train.cli import main

sys.exit(main())
