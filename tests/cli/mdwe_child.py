"""Child process for test_mdwe_torch: installs the seccomp filter systemd uses for
MemoryDenyWriteExecute=yes (src/shared/seccomp-util.c: mmap with PROT_WRITE|PROT_EXEC,
mprotect/pkey_mprotect adding PROT_EXEC and shmat with SHM_EXEC fail with EPERM),
then proves the filter bites and runs the DNAC controller with its torch trainer.

Prints one JSON line with the results. x86_64 only.
"""

from __future__ import annotations

import ctypes
import json
import mmap
import struct
import sys

AUDIT_ARCH_X86_64 = 0xC000003E
NR_MMAP, NR_MPROTECT, NR_SHMAT, NR_PKEY_MPROTECT = 9, 10, 30, 329
RET_ALLOW, RET_EPERM = 0x7FFF0000, 0x00050000 | 1
LD_W_ABS, JEQ_K, JSET_K, AND_K, RET_K = 0x20, 0x15, 0x45, 0x54, 0x06
ARG2 = 16 + 2 * 8  # seccomp_data.args[2], low 32 bits (little endian)


def assemble(lines: list[tuple]) -> list[bytes]:
    """(label or None, code, k, jt_label, jf_label) -> BPF instructions (relative jumps)."""
    where = {lab: i for i, (lab, *_rest) in enumerate(lines) if lab}
    out = []
    for i, (_lab, code, k, jt, jf) in enumerate(lines):
        off = lambda lab: 0 if lab is None else where[lab] - i - 1  # noqa: E731
        out.append(struct.pack("HBBI", code, off(jt), off(jf), k))
    return out


def install() -> None:
    prog = assemble([
        (None, LD_W_ABS, 4, None, None),                      # arch
        (None, JEQ_K, AUDIT_ARCH_X86_64, None, "allow"),
        (None, LD_W_ABS, 0, None, None),                      # syscall nr
        (None, JEQ_K, NR_MMAP, "mmap", None),
        (None, JEQ_K, NR_MPROTECT, "mprotect", None),
        (None, JEQ_K, NR_PKEY_MPROTECT, "mprotect", None),
        (None, JEQ_K, NR_SHMAT, "shmat", None),
        (None, RET_K, RET_ALLOW, None, None),
        ("mmap", LD_W_ABS, ARG2, None, None),                 # prot
        (None, AND_K, 0x6, None, None),                       # PROT_WRITE | PROT_EXEC
        (None, JEQ_K, 0x6, "deny", "allow"),
        ("mprotect", LD_W_ABS, ARG2, None, None),             # prot
        (None, JSET_K, 0x4, "deny", "allow"),                 # PROT_EXEC
        ("shmat", LD_W_ABS, ARG2, None, None),                # shmflg
        (None, JSET_K, 0o100000, "deny", "allow"),            # SHM_EXEC
        ("allow", RET_K, RET_ALLOW, None, None),
        ("deny", RET_K, RET_EPERM, None, None),
    ])
    code = b"".join(prog)
    buf = ctypes.create_string_buffer(code)

    class SockFprog(ctypes.Structure):
        _fields_ = [("len", ctypes.c_ushort), ("filter", ctypes.c_void_p)]

    fprog = SockFprog(len(prog), ctypes.addressof(buf))
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(38, 1, 0, 0, 0) != 0:  # PR_SET_NO_NEW_PRIVS
        raise OSError(ctypes.get_errno(), "PR_SET_NO_NEW_PRIVS")
    if libc.prctl(22, 2, ctypes.byref(fprog), 0, 0) != 0:  # PR_SET_SECCOMP, FILTER
        raise OSError(ctypes.get_errno(), "PR_SET_SECCOMP")


def main() -> int:
    out: dict = {}
    if "--no-filter" not in sys.argv:
        install()
    try:
        mmap.mmap(-1, 4096, prot=mmap.PROT_READ | mmap.PROT_WRITE | mmap.PROT_EXEC)
        out["wx_mmap_denied"] = False
    except PermissionError:
        out["wx_mmap_denied"] = True
    libc = ctypes.CDLL(None, use_errno=True)
    libc.mmap.restype = ctypes.c_void_p
    libc.mmap.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int, ctypes.c_int, ctypes.c_int, ctypes.c_long]
    page = libc.mmap(None, 4096, 0x1 | 0x2, 0x02 | 0x20, -1, 0)  # RW, MAP_PRIVATE|ANONYMOUS
    out["mprotect_exec_denied"] = libc.mprotect(ctypes.c_void_p(page), 4096, 0x1 | 0x4) != 0
    import numpy as np
    import torch

    from dnacd.training.build import build_controller

    c = build_controller("dnac", {}, lockstep=True, seed=1)
    rng = np.random.default_rng(0)
    for k in range(1000):  # 4 s of 250 Hz samples: several replay buffers of M = 100
        x = rng.normal(0, 0.1, 2)
        u = c.update(k * 4000, x, rng.normal(0, 0.5, 2), np.zeros(2), np.zeros(2), rng.normal(0, 0.1, 2))
        assert np.all(np.isfinite(u))
    out["trainer_cycles"] = c.health().cycles
    out["last_loss"] = c.snapshot().get("last_loss")
    out["torch"] = torch.__version__
    c.close()
    print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
