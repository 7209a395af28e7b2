"""What several test modules share (tests/README.md lists the modules): paths, example
configs, the fake DAQ backend, the serial and fault rigs, the composed service loop,
subprocess and endpoint helpers, the hardware options. Test modules never import each
other; they import from here."""

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DEPLOY = ROOT / "deploy"
# The installed console script, beside the interpreter running the tests.
CHAMBER = str(Path(sys.executable).with_name("chamber"))
