"""What several test modules share: paths, the fake DAQ backend, the composed service loop,
subprocess line readers, the hardware options. Test modules never import each other."""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DEPLOY = ROOT / "deploy"
