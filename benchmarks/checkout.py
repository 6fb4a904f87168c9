"""Import this first in a benchmark: the checkout's package sources win over an installed, possibly
older copy, and a benchmark runs without sourcing the workspace (ROS parts still need it)."""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for _pkg in sorted(ROOT.glob("softarm_*/package.xml"), reverse=True):
    sys.path.insert(0, str(_pkg.parent))
