"""Sub-commands of the ``tmskills`` command line, one module each."""
