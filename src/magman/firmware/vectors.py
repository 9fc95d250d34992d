"""Moved to :mod:`magman.firmware_vectors` (the vectors come from simulate(), above the loops).

The old path keeps working for one release and warns.
"""

from __future__ import annotations

from magman.deprecation import moved_names

__getattr__ = moved_names(__name__, dict.fromkeys(
    ("QUICK_CASES", "STEP_CASES", "_inject_nan", "kernel_vectors", "recorded_inputs",
     "step_case_scenario", "step_vectors", "write_vectors_c"), "magman.firmware_vectors"))
