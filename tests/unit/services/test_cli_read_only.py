"""The command line's one line for a read-only folder (the real mount: tests/integration/services/test_read_only_data.py)."""

from __future__ import annotations

import argparse
import errno
from pathlib import Path

from phasecat.services.cli import read_only_message


def test_a_read_only_file_system_names_the_folder_and_the_file(tmp_path: Path) -> None:
    log = tmp_path / "data" / "logs" / "worker.log"
    exc = OSError(errno.EROFS, "Read-only file system", str(log))
    try:
        raise RuntimeError("the worker could not start") from exc
    except RuntimeError as wrapped:  # found through the chain of causes
        message = read_only_message("campaign", argparse.Namespace(), wrapped)
    assert message is not None and message.startswith(f"phasecat campaign: error: the folder {tmp_path}"), message
    assert f"is read-only (cannot write {log})" in message and "PHASECAT_DATA_DIR" in message


def test_other_errors_are_left_to_the_other_messages(tmp_path: Path) -> None:
    args = argparse.Namespace()
    assert read_only_message("status", args, OSError(errno.ENOSPC, "No space left on device", str(tmp_path))) is None
    assert read_only_message("status", args, RuntimeError("boom")) is None
    # permission denied in a folder that can be written (root, or a file of its own): not a read-only folder
    assert read_only_message("status", args, PermissionError(errno.EACCES, "denied", str(tmp_path / "x"))) is None
