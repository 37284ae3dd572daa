"""Imported by Python at start-up in every process whose ``PYTHONPATH`` holds this folder
(``site`` imports the first ``sitecustomize`` on the path): when ``FARA_GYM_BLOCK_EXTRAS``
is 1, set by the ``block_extras`` plugin in the test process, the optional extras are
blocked in this process too, so a test's subprocesses see the core install the test
process sees (``block_extras.py``). Without the variable it does nothing.
"""

import os

if os.environ.get("FARA_GYM_BLOCK_EXTRAS") == "1":
    import block_extras  # noqa: F401  (blocks on import)
