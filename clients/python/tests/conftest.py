import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
# The bridge's modules and the message mirrors, as the bridge's own entry point finds them.
sys.path[:0] = [str(HERE.parent / "franka"), str(HERE.parent), str(HERE)]
