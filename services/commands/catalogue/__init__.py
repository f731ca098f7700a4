"""``phasecat catalogue serve|ls|get|history|diff|export|publish``.

``serve`` runs the HTTP service.  The other commands talk to a server when
``--url`` (or ``PHASECAT_CATALOGUE_URL``) is given, and otherwise open the
database of ``--database-url`` / ``PHASECAT_DATABASE_URL`` directly
(embedded mode: no server needed).  Writes to a server need a token with the
write scope in ``--token`` or ``PHASECAT_API_TOKEN``.

The actions: :mod:`.query` (``ls``, ``get``, ``history``, ``diff``, ``export``), :mod:`.edit`
(``publish``, ``medium set``, ``retract``, ``alias``), :mod:`.serve` (``serve``, ``snapshot``);
:mod:`.common` holds what they share (server or database, one-line errors, ``--channel``, ``--json``);
:mod:`.parser` builds the arguments and names each action's function.
"""

from .parser import register

__all__ = ["register"]
