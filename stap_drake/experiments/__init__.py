"""Campaigns and studies built on single runs: law comparisons, parameter sweeps,
seeded obstacle crossings and the perception campaign.

These are libraries: the command line (:mod:`stap_drake.cli`) parses the
options and calls them; nothing here imports the command line.
"""
