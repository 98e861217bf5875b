"""``python -m singleshot6d.data.check``."""
import sys

from singleshot6d.data.check import main

sys.exit(main())
