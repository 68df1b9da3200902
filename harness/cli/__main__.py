"""``python -m harness.cli`` is the ``raybench`` command."""
import sys

from harness.cli import main

sys.exit(main())
