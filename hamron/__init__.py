"""hamron: multi-robot social navigation (simulator, HAMRON policy, training, sandbox)."""

import os

# numba's and torch's OpenMP threads spin while they wait by default; on a machine whose cores
# are busy (a trainer beside a sandbox, CI) that made parallel kernels 1.5-80x slower than
# serial ones. Passive waiting costs about nothing here. Set before numba starts its pool;
# a user's own setting wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

__version__ = "0.1.0"
