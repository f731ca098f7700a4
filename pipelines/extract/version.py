"""The extraction algorithm's version, stamped on every table and result it makes."""

from __future__ import annotations

ALGORITHM_VERSION = "extract-1.2.2"
