"""Hypothesis profiles of the safety tests (chosen with `--hypothesis-profile`).

The property tests take their example counts from `safety_support.fuzz`, scaled by the
active profile's `max_examples` (100 by default). `quadgw-mutation` runs a fifth of them,
derandomised, so that every mutant meets the same examples (`make mutation`). No profile
writes an example database.
"""

from __future__ import annotations

from hypothesis import settings

settings.register_profile("quadgw-mutation", max_examples=20, derandomize=True,
                          database=None, deadline=None)
