"""Perception as processes on an LCM bus: the world's camera, the vision computer, the
planner's source.

- :mod:`.world`: ``stap-drake world-camera`` renders the scene and publishes images.
- :mod:`.perceive`: ``stap-drake perceive`` detects and filters, publishes estimates.
- :mod:`.source`: ``perception: !Lcm {...}``, the planner's source reading them.
- :mod:`.messages`: what goes on the bus.
"""
