"""Where dnacd's control socket lives.

One function, :func:`socket_path`, decides it so that the daemon (``dnacd run``)
and every client (``dnacd status``/``stop``/...) agree without talking first.
"""

from __future__ import annotations

import os
import stat

SOCKET_NAME = "dnacd.sock"
SYSTEM_RUNTIME_DIR = "/run/dnacd"


class SocketPathError(RuntimeError):
    """The socket's directory exists but is unsafe to use (wrong owner)."""


def socket_path(configured: str, *, environ: "os._Environ | dict | None" = None,
                uid: int | None = None, system_dir: str = SYSTEM_RUNTIME_DIR,
                tmp_root: str = "/tmp") -> str:
    """Return the control socket path for config ``[control] socket_path``.

    A non-empty ``configured`` value wins (``~`` expanded, made absolute).
    An empty string picks, in order:

    1. ``$RUNTIME_DIRECTORY/dnacd.sock`` (systemd ``RuntimeDirectory=dnacd``;
       systemd may list several directories separated by ``:``, the first is used);
    2. ``/run/dnacd/dnacd.sock`` if that directory exists and is writable, or
       already holds the socket (a client in the socket's group may read the
       0750 directory without being able to write it);
    3. ``$XDG_RUNTIME_DIR/dnacd.sock`` if set;
    4. ``/tmp/dnacd-<uid>/dnacd.sock``; the directory is created with mode 0700,
       and refused (:class:`SocketPathError`) if another user owns it, because
       whoever owns the directory could swap the socket.

    ``environ``, ``uid``, ``system_dir`` and ``tmp_root`` exist for tests.
    """
    env = os.environ if environ is None else environ
    if configured:
        return os.path.abspath(os.path.expanduser(configured))
    runtime = env.get("RUNTIME_DIRECTORY", "")
    if runtime:
        return os.path.join(runtime.split(":")[0], SOCKET_NAME)
    if os.path.isdir(system_dir) and os.access(system_dir, os.W_OK | os.X_OK):
        return os.path.join(system_dir, SOCKET_NAME)
    try:
        if stat.S_ISSOCK(os.stat(os.path.join(system_dir, SOCKET_NAME)).st_mode):
            return os.path.join(system_dir, SOCKET_NAME)
    except OSError:
        pass
    xdg = env.get("XDG_RUNTIME_DIR", "")
    if xdg:
        return os.path.join(xdg, SOCKET_NAME)
    uid = os.getuid() if uid is None else uid
    directory = os.path.join(tmp_root, f"dnacd-{uid}")
    try:
        os.mkdir(directory, 0o700)
    except FileExistsError:
        pass
    st = os.lstat(directory)
    if not stat.S_ISDIR(st.st_mode) or st.st_uid != uid:
        raise SocketPathError(
            f"{directory} exists but is not a directory owned by uid {uid}; "
            "remove it or set [control] socket_path")
    if st.st_mode & 0o077:
        os.chmod(directory, 0o700)
    return os.path.join(directory, SOCKET_NAME)
