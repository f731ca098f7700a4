"""Reference inputs and harnesses for the tests and the benchmarks (as ``numpy.testing`` is NumPy's).

``phasecat.testing`` is not imported by the rest of the package; the suite (``tests/``) and ``bench/``
both take what they share from here, so that the benchmarks never import the tests:

* :mod:`.captures` — synthetic DNG captures with known truth and their error metrics;
* :mod:`.dense` — all-orders captures of dense media and the shape errors of the multiple-scattering fit;
* :mod:`.calibration` — a synthetic rig calibrated end to end;
* :mod:`.frames` — many noisy brackets of one simulated screen (the pipeline's frame sets);
* :mod:`.catalogue` — phase-function tables, tokens, a live uvicorn server, a throw-away PostgreSQL;
* :mod:`.servers` — redis-server, versitygw and Celery worker processes on 127.0.0.1;
* :mod:`.load` — a bounded load run through the capture-agent and the workers;
* :mod:`.faults` — fault-injection tasks that test workers load (``PHASECAT_EXTRA_TASK_MODULES``).

The servers and PostgreSQL need the test extra (``pip install 'phasecat[all,test]'``) and the binaries
``make test`` uses; nothing here is imported before it is needed.
"""
