"""hamron's browser sandbox (installed as the package ``hamron_app``; the folder is ``app/``).

``hamron-viz serve`` starts one process that serves two things on 127.0.0.1 (``--host`` to
change): a FastAPI app under uvicorn (``--port``, default 8000: the REST API, its OpenAPI page at
``/docs``, and the landing page ``static/index.html``) and a viser server (``--viser-port``,
default 8080, the next free port if taken) with the 3D scene and its GUI panel.

Modules
-------
- :mod:`.server`: ``create_app(scenario, policy=..., viser_port=..., workspace=..., ...)``
  builds the FastAPI app (its JSON shapes are the pydantic models of :mod:`.schema`); its lifespan starts the viser server, the scene, the GUI and the tick
  thread, and stops them on exit. Tests build it in-process with ``TestClient``.
- :mod:`.sandbox`: :class:`~.sandbox.Sandbox`, the live world: one scenario, one environment of
  the core simulator, a policy per robot, playback, editing, metrics. No viser in it.
- :mod:`.scene`: :class:`~.scene.SceneView`, which draws :class:`~.sandbox.WorldSnapshot` values.
- :mod:`.gui`: the GUI panel (:class:`~.gui.SandboxGui`) and the editor's click tools
  (:class:`~.gui.EditorTools`).
- :mod:`.editor`: pure scenario edits (add, move, delete, clear; conversion of a random draw to
  fixed entities), each validated by the one pydantic ``Scenario`` schema plus overlap checks.
- :mod:`.catalog`: what the sandbox offers from a workspace (the user's ``scenarios/``,
  ``checkpoints/``, ``runs/``, ``recordings/``; default the current folder) and from what hamron
  ships (read-only): scenarios, checkpoints (the default policy is the newest ``hamron*``
  checkpoint, else any checkpoint, else ORCA), recordings.
- :mod:`.cli`, :mod:`.shots`: the command line and ``hamron-viz screenshot``.

Threads and the lock
--------------------
Three kinds of threads touch the world: uvicorn's worker threads (the sync API handlers), viser's
thread pool (GUI callbacks and scene clicks) and the tick thread (playback at ``speed / dt``
ticks per second, i.e. real time at speed 1). They all go through ``Sandbox`` methods, and every
method holds ``Sandbox.lock`` (an ``RLock``) for its whole read-modify-publish: no two changes
interleave, and nothing reads a half-changed world. Policies and the simulator run inside the
lock too.

How the scene updates
---------------------
After each change the sandbox builds a ``WorldSnapshot`` (the new state's arrays, which the
simulator never mutates, plus small copies) and calls its listeners (``Sandbox.add_listener``:
the scene and the GUI), still under the lock; its messages go to ``Sandbox.on_message``. ``SceneView.update(snapshot)`` wraps the frame in ``server.atomic()`` and assigns
new arrays to existing handles (``handle.batched_positions = ...``, ``handle.points = ...``);
bodies are instanced meshes (one node for all humans, one for all robots, ...). Nodes are
re-created only when a count changes (an entity added or removed, an overlay mode switched). An
editor click therefore reaches the scene synchronously: handler, validation, new simulator,
reset, redraw. viser drops superseded updates a slow client has not been
sent yet.

Episodes and editing
--------------------
The sandbox runs evaluation's ``remove`` end mode: a robot that arrives or collides leaves the
world and is drawn faded where it finished (green: arrived, red: collided); the episode ends when
all are finished or at ``max_steps``, and the last frame stays on screen (the core's auto-reset is
held back); Play (or "Loop episodes") starts the next one. Editing works on fixed entities: the
first edit of a scenario drawn at random turns the current draw into fixed obstacles, humans (they
walk back and forth between start and goal) and robots; "Randomise" draws again from the
generation parameters kept aside. Every edit restarts the episode, paused.
"""
