"""Test-suite settings.

Property-based tests (hypothesis) are derandomized by default: each test draws the same
examples on every run, so a green suite stays green and a red one is reproducible. New
random examples: ``TELEOP_HYPOTHESIS=random ./tn test`` (and ``benchmarks/fuzz.py`` runs
the hostile-input checkers for hundreds of thousands of cases).
"""

from __future__ import annotations

import os

from hypothesis import settings

settings.register_profile("derandomized", derandomize=True)
settings.register_profile("random", derandomize=False)
settings.load_profile(os.environ.get("TELEOP_HYPOTHESIS", "derandomized"))
