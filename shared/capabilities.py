"""The one Linux capability the stack uses: CAP_IPC_LOCK, so that zenoh may lock its
shared-memory pages (it ``mlock``s every segment it makes or maps) as a user, not root.

The image gives its Python interpreter CAP_IPC_LOCK as a *permitted* file capability only
(no effective bit: a container without ``cap_add: [IPC_LOCK]`` starts it all the same and
simply does not get it).  A process that was given it makes it effective here, before its
first Zenoh session; one that was not goes on without, and zenoh's pages are then bounded
by the memlock limit.
"""

from __future__ import annotations

import ctypes
import sys

CAP_IPC_LOCK = 14
_VERSION_3 = 0x20080522       # _LINUX_CAPABILITY_VERSION_3: two 32-bit words per set


class _Header(ctypes.Structure):
    _fields_ = [("version", ctypes.c_uint32), ("pid", ctypes.c_int)]


class _Data(ctypes.Structure):
    _fields_ = [("effective", ctypes.c_uint32), ("permitted", ctypes.c_uint32),
                ("inheritable", ctypes.c_uint32)]


def ipc_lock() -> str:
    """Make CAP_IPC_LOCK effective where it is permitted: "effective" (now or already),
    "not permitted", or "unsupported" (not Linux)."""
    if not sys.platform.startswith("linux"):
        return "unsupported"
    libc = ctypes.CDLL(None, use_errno=True)
    header, data = _Header(_VERSION_3, 0), (_Data * 2)()
    if libc.capget(ctypes.byref(header), data) != 0:
        return "unsupported"
    bit = 1 << CAP_IPC_LOCK
    if data[0].effective & bit:
        return "effective"
    if not data[0].permitted & bit:
        return "not permitted"
    data[0].effective |= bit
    return "effective" if libc.capset(ctypes.byref(header), data) == 0 else "not permitted"
