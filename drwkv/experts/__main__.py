"""``python -m drwkv.experts``: see ``drwkv.experts.cli``."""
import sys

from drwkv.experts.cli import main

sys.exit(main())
