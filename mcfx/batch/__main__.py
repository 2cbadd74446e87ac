"""`python -m mcfx.batch JOB.json [--parent PID]`: one clip of a batch (started by the local runner)."""

import sys

from mcfx.batch.worker import main

sys.exit(main())
