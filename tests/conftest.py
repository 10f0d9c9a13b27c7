"""Hypothesis profiles: ``suite`` (default) and ``mutation`` (the mutation run's fast
selection, see pyproject ``[tool.mutmut]``), chosen by ``HYPOTHESIS_PROFILE``."""

import os

from hypothesis import settings

settings.register_profile("suite", max_examples=60, deadline=None)
settings.register_profile("mutation", max_examples=8, deadline=None, derandomize=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "suite"))
