"""A plugin module whose import crashes the process with SIGSEGV (a native extension reading
address 0). Registered only by tests, never imported by them: only a probe's child imports it."""
import ctypes

ctypes.string_at(0)


class SegfaultsAtImport:  # never reached
    pass
