"""Policies: one interface (:mod:`~hamron.policy.base`, observation batch -> action batch) for
the HAMRON network (:mod:`~hamron.policy.hamron_net`), the non-learned baselines
(:mod:`~hamron.policy.baselines`, with ORCA's solver in :mod:`~hamron.policy.orca`), checkpoint
files (:mod:`~hamron.policy.checkpoint`) and finding a policy by name or path
(:mod:`~hamron.policy.registry`: ``load_policy``).
"""
