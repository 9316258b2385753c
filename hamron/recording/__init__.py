"""Rerun recordings (rerun-sdk 0.41), one module per job:

- :mod:`~hamron.recording.layout`: the names a recording is made of (application id,
  timelines, entity paths), shared by the writer and the reader;
- :mod:`~hamron.recording.world`: the drawing of one frame of a world (:class:`WorldFrame` and
  its Rerun archetypes), for training's evaluation episodes and the sandbox alike;
- :mod:`~hamron.recording.viewer`: the wheel's native ``rerun`` binary: where it is, its private
  home, the web viewer it serves, and viewer URLs;
- :mod:`~hamron.recording.blueprint`: the Rerun blueprints that lay a recording out (tabs,
  plots, one 2D view per episode), written into every file;
- :mod:`~hamron.recording.writer`: :class:`TrainRecorder`, a training run's ``train.rrd``
  (scalars, evaluation worlds, resume-append, live streaming);
- :mod:`~hamron.recording.episodes`: :class:`EpisodeRecorder`, the sandbox's episode recordings
  (``recordings/NAME.rrd``);
- :mod:`~hamron.recording.review`: :class:`ViewerHub`, the local web viewer for live runs and for
  opening any ``.rrd`` (``hamron-viz review``);
- :mod:`~hamron.recording.reader`: reading a recording back (scalars, entity paths, blueprint, a summary).
"""
