"""Tactile skills planned on a point-cloud scan: scan -> surface model -> pattern -> skill -> CSV.

Each step is one module, importing only from those before it:
``scan`` (a virtual depth sensor), ``surface_model`` (a smooth height map fitted to the
cloud), ``patterns`` (the four basic wiping motions in the surface's (u, v) parameters),
``planner`` (path -> timed :class:`tmskills.skill.Skill`) and ``csv_io`` (skills as files).
"""
