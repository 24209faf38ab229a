"""Test-session settings.

JAX's persistent compilation cache is process-wide: once an in-process call of the ``isac``
script's ``main()`` turned it on, every later compile of the session would read and write the
user's cache folder (and one such write crashed the interpreter in a full run). The tests of
the cache itself run in child processes with their own ``FGRAPH_JAX_CACHE``.
"""

import os

os.environ["FGRAPH_JAX_CACHE"] = "off"
