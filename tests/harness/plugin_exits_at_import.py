"""A plugin module that ends the process that imports it (``sys.exit(0)`` at import), as a
broken or hostile third-party renderer could. Registered only by tests, never imported by them."""
import sys

sys.exit(0)


class ExitsAtImport:  # never reached
    pass
