"""Test-suite settings shared by every folder.

Property tests run derandomized by default, so CI sees the same cases on every run and main
stays green for the reason it was green; ``HYPOTHESIS_PROFILE=explore`` draws fresh cases
on every run when hunting for new failures (tests that set their own ``max_examples`` keep it).
"""

from __future__ import annotations

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, print_blob=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
