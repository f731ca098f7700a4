"""The pipeline workers.

* :mod:`.names` — the task names and queues (all a sender needs);
* :mod:`.app` — the Celery configuration and a sender's app (:func:`~.app.client_app`), no task code;
* :mod:`.registry` — a worker's app (:func:`~.registry.create_app`): every task registered, the pool
  process hooks;
* :mod:`.base` — the task base (delivery cap, retries, time limits, metrics);
* :mod:`.extract`, :mod:`.simulate`, :mod:`.render` — one module per kind of work: thin tasks (message
  in, use case of :mod:`..usecases`, message out) added by its ``register(app)``;
* :mod:`.recovery` — what a killed embedded worker held, queued again.
"""
