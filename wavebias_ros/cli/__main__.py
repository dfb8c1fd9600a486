"""``python -m wavebias_ros.cli ...`` (what the Makefile runs), the same as ``wavebias ...``."""
import sys

from .main import main

sys.exit(main())
