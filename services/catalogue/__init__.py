"""The catalogue service: versioned phase functions per medium and colour channel.

* :mod:`.repository` — storage rules (numbering, idempotency, immutability, aliases);
* :mod:`.api` — FastAPI app (``create_app``) under ``/api/v1`` plus the HTML page;
* :mod:`.publish` — ``publish_extraction_result`` for the pipeline workers;
* :mod:`.exports`, :mod:`.plots` — files and images of a version;
* :mod:`.snapshot` — a static copy of the page for offline viewing;
* :mod:`.client` — a small HTTP client.
"""
