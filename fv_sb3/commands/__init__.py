"""The logic of the command-line scripts (``experiments/``, ``hpo/``): each script's options, their checks
before any work, and its steps, so that a script reads top to bottom in a few lines and the tests import
the logic from here. It may import every room but :mod:`fv_sb3.launch` (a script imports the Ray launcher
itself, only with ``--launcher ray``); no room imports it.
"""
