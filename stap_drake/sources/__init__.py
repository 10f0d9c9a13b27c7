"""The sources seam: where the target and the obstacles are, and how fast they move.

- :mod:`stap_drake.sources.config`: the motions, the target and obstacle specs
  and their shapes, with their checks (the ``target:`` and ``obstacles:``
  scenario fields);
- :mod:`stap_drake.sources.scripted`: the scripted source systems built from them.
"""
