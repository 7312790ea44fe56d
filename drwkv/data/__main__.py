"""``python -m drwkv.data``."""
import sys

from drwkv.datasets.cli import main

sys.exit(main())
