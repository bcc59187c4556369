"""The 2D CTF game: pure rules and numba kernels over batched arrays.

numba's OpenMP threading layer spin-waits by default, which stalls parallel kernels for
milliseconds on a shared 2-core machine; a passive wait policy avoids that (set before numba
starts its threads; an explicit ``OMP_WAIT_POLICY`` in the environment wins).
"""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
