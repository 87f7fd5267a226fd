"""Valgrind client requests from Python: the special instruction sequence of valgrind.h
(``VALGRIND_DO_CLIENT_REQUEST``, amd64), run from a small executable page through ctypes. Natively
the sequence is a no-op that returns the default (0); under Valgrind it asks the tool to act.
Used by the counted process (``harness.instructions``) to switch callgrind's instrumentation on
around the renders it counts, so that start-up runs at Valgrind's uninstrumented speed."""
from __future__ import annotations

import ctypes
import mmap
import platform

_CODE = bytes.fromhex(
    "4889f8"  # mov rax, rdi: the request's six words, as valgrind.h passes them
    "31d2"  # xor edx, edx: the default result
    "48c1c703" "48c1c70d" "48c1c73d" "48c1c733"  # rol rdi by 3, 13, 61, 51: the preamble (no-op)
    "4887db"  # xchg rbx, rbx: the request itself
    "4889d0"  # mov rax, rdx: its result
    "c3")  # ret
#: valgrind.h and callgrind.h's request numbers
RUNNING_ON_VALGRIND = 0x1001
_CALLGRIND = (ord("C") << 24) | (ord("T") << 16)
DUMP_STATS, ZERO_STATS, START_INSTRUMENTATION, STOP_INSTRUMENTATION = (
    _CALLGRIND, _CALLGRIND + 1, _CALLGRIND + 4, _CALLGRIND + 5)
_fn = None


def supported() -> bool:
    """Whether this machine runs the sequence (x86-64 Linux, the platform it is written for)."""
    return platform.system() == "Linux" and platform.machine() in ("x86_64", "AMD64")


def request(code: int, *args: int) -> int:
    """Send the request ``code`` with up to five arguments; its result (0 when not under Valgrind)."""
    global _fn
    if not supported():
        raise RuntimeError(f"Valgrind client requests are written for x86-64 Linux, not {platform.machine()}")
    if _fn is None:
        page = mmap.mmap(-1, mmap.PAGESIZE, prot=mmap.PROT_READ | mmap.PROT_WRITE | mmap.PROT_EXEC)
        page.write(_CODE)
        addr = ctypes.addressof(ctypes.c_char.from_buffer(page))
        _fn = (ctypes.CFUNCTYPE(ctypes.c_ulong, ctypes.POINTER(ctypes.c_ulong))(addr), page)
    words = (ctypes.c_ulong * 6)(code, *args, *([0] * (5 - len(args))))
    return int(_fn[0](words))
