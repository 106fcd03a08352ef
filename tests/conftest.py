"""Suite-wide settings.

Hypothesis runs *repeatable* by default (a fixed example sequence), so CI and a fresh clone see
the same examples every run; ``DCDEA_HYPOTHESIS=explore bash scripts/test.sh`` draws new ones
(what a developer does to hunt for counterexamples; a find is then pinned with @example).
"""

import os

from hypothesis import settings

settings.register_profile("repeatable", derandomize=True, print_blob=True)
settings.register_profile("explore", derandomize=False, print_blob=True)
settings.load_profile(os.environ.get("DCDEA_HYPOTHESIS", "repeatable"))
