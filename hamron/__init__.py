"""hamron: multi-robot social navigation (simulator, HAMRON policy, training, sandbox)."""

__version__ = "0.1.0"
