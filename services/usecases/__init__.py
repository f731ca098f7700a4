"""The application layer: what the pipeline does, called the same way by every entry point.

* :mod:`.extract` — a frame set (an :class:`~phasecat.schemas.ExtractionRequest`) into a stored,
  published :class:`~phasecat.schemas.ExtractionResult`, with its preview asked for;
* :mod:`.capture` — FrameCaptured messages into the job tables;
* :mod:`.simulate` — a :class:`~phasecat.schemas.SimulationRequest` into a stored result;
* :mod:`.render` — a catalogued medium's preview, stored and attached to its versions; its
  :func:`~.render.load_render_inputs` is also what ``phasecat render --medium`` renders;
* :mod:`.channels` — which channel's table stands in for a missing one;
* :mod:`.results` — the idempotent "find the stored result or compute and store it" step;
* :mod:`.errors` — :class:`~.errors.PermanentError` and :class:`~.errors.TransientError`.

Each use case takes its inputs as messages, IDs and keys plus the handles it works with (object store,
job tables, catalogue, a callable for the render queue) and returns a typed outcome.  The arrows point
one way: the Celery tasks (:mod:`..worker`) and the commands (:mod:`..commands`) call these modules;
these call the science (:mod:`phasecat.pipelines`), the stores, the job tables and the catalogue, and
never Celery, a task module or a command.
"""
