"""Hypothesis profiles: ``suite`` (default) and ``mutation`` (the mutation run's fast
selection, see pyproject ``[tool.mutmut]``), chosen by ``HYPOTHESIS_PROFILE``."""

import os

from hypothesis import Phase, settings

settings.register_profile("suite", max_examples=60, deadline=None)
# No shrinking: a mutant only needs one failing example, not the smallest.
settings.register_profile(
    "mutation",
    max_examples=8,
    deadline=None,
    derandomize=True,
    phases=(Phase.explicit, Phase.generate),
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "suite"))
