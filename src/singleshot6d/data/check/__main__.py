"""``python -m singleshot6d.data.check``."""
import sys

from singleshot6d.core.errors import run_tool
from singleshot6d.data.check import main

sys.exit(run_tool(main))
