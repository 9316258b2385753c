"""Named bundles: how a kernel with many inputs takes them.

A kernel with many inputs takes them as bundles, ``typing.NamedTuple`` classes decorated with
``@bundle``, built by name at the call site, so that a swapped argument cannot silently corrupt
a result. Their fields keep stable types (float64, int64 and bool arrays, Python floats and ints)
so that numba compiles each kernel once.

A bundle crosses into numba as a plain tuple and the kernel's per-environment function rebuilds
the named tuple (``movers = Movers(*movers)``) to read its fields by name. ``Movers.pack(p0=...,
...)`` (every field required, by keyword) builds that plain tuple directly; a ``Movers(...)``
instance works too (the kernels' Python wrappers pass ``tuple(bundle)``). Why plain tuples:

- numba 0.68 types a named-tuple argument in Python, where a plain tuple takes its C fast path,
  and building a named tuple by keyword is a few times slower than ``pack``: with some twenty
  bundles a step, the two made the single-environment step markedly slower (figures in
  ``docs/performance.md``);
- a named tuple in a cached kernel's signature is pickled into numba's cache index by class, and
  numba unpickles an index before it checks whether it is stale: a renamed class would make the
  stale index raise instead of being ignored;
- a named tuple made inside a kernel cannot be used in a ``prange`` body (NameError in numba
  0.68's parfor lowering), hence the rebuild in the per-environment function, not in the twin.
"""

from __future__ import annotations


def bundle(cls: type) -> type:
    """Give the named tuple class ``cls`` a ``pack(**fields) -> tuple`` static method: its
    fields, every one required by keyword, as a plain tuple in field order (``cls(*packed)``
    rebuilds the named tuple)."""
    names = ", ".join(cls._fields)
    # One generated function, as collections.namedtuple generates its __new__: a Python call
    # with keyword arguments and nothing else (the speed is the point, see the module docstring).
    cls.pack = staticmethod(eval(f"lambda *, {names}: ({names},)", {}))
    return cls
