"""Test-session settings (an entry point, like the console script).

Mesa's software rasterizer renders inline (``LP_NUM_THREADS=0``) unless the
user chose otherwise: its worker threads fight the simulation for the cores
(docs/design.md 3). Library code never sets this; entry points do.
"""

import os

os.environ.setdefault("LP_NUM_THREADS", "0")
