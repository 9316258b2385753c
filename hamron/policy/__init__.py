"""Policies: one interface (:mod:`~hamron.policy.base`, observation batch -> action batch) for
the learned networks (:mod:`~hamron.policy.networks`: HAMRON in :mod:`~hamron.policy.hamron_net`,
the Table I baselines LiDAR-Nav and HEIGHT in :mod:`~hamron.policy.lidar_nav` and
:mod:`~hamron.policy.height`, their shared blocks in :mod:`~hamron.policy.layers`, acting through
:mod:`~hamron.policy.learned`), the non-learned baselines (:mod:`~hamron.policy.baselines`, with
ORCA's solver in :mod:`~hamron.policy.orca`), checkpoint files (:mod:`~hamron.policy.checkpoint`)
and finding a policy by name or path (:mod:`~hamron.policy.registry`: ``load_policy``).
"""
