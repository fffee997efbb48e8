"""Where a station listens: a Unix domain socket only its user can open (mode 0600, in a 0700 directory)."""

from __future__ import annotations

import os
import socket
import stat
import tempfile
from pathlib import Path

from groundstation.errors import GroundStationError

SOCKET_NAME = "groundstation.sock"


def default_socket_path() -> Path:
    """``$XDG_RUNTIME_DIR/groundstation.sock`` (the user's runtime directory), else
    ``<tmp>/groundstation-<uid>/groundstation.sock`` in a private directory made for it."""
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    if runtime and Path(runtime).is_dir():
        return Path(runtime) / SOCKET_NAME
    return Path(tempfile.gettempdir()) / f"groundstation-{os.getuid()}" / SOCKET_NAME


def private_directory(path: Path) -> None:
    """Make the socket's directory when missing (mode 0700); refuse one another user could enter or replace."""
    directory = path.parent
    directory.mkdir(mode=0o700, parents=True, exist_ok=True)
    info = directory.stat()
    if info.st_uid != os.getuid() or (info.st_mode & 0o022 and not info.st_mode & stat.S_ISVTX):
        raise GroundStationError(f"{directory}: not a private directory of this user; pick another --socket")


def station_listening(path: Path) -> bool:
    """True when a process accepts connections on the socket ``path``."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as probe:
        try:
            probe.connect(str(path))
        except OSError:
            return False
    return True


def claim_socket_path(path: Path) -> None:
    """Make ``path`` free for a new station: refuse when a station serves there, remove a dead one's socket."""
    private_directory(path)
    if not path.exists() and not path.is_symlink():
        return
    if station_listening(path):
        raise GroundStationError(
            f"a station already serves on {path}: attach with `groundstation tui --attach` or stop it first"
        )
    if not stat.S_ISSOCK(path.lstat().st_mode):
        raise GroundStationError(f"{path} exists and is not a socket; pick another --socket")
    path.unlink()
