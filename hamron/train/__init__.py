"""IPPO training: :mod:`~hamron.train.config` (``TrainConfig``, the fields of ``hamron train``),
:mod:`~hamron.train.ppo` (the ``Trainer``: ``collect()`` a rollout, ``learn(rollout)``, save and
resume; ``gae`` and ``ppo_loss``), :mod:`~hamron.train.progress` (``progress.json``, written
after every update), :mod:`~hamron.train.cli` (``hamron train`` and
``hamron export``). The run's Rerun recording is :mod:`hamron.recording`.
"""
