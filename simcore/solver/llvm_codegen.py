"""LLVM's code generation for Taichi's CPU backend: one repeated pass turned off.

Taichi 1.7 optimises a CPU kernel's LLVM module once, when it compiles it (O3, then its own
loop strength reduction, induction-variable and GEP passes), and the offline cache stores that
optimised module. Every process that launches the kernel hands the module to LLVM's JIT, whose
code generator runs loop strength reduction (LSR) a second time, on IR that has had it already.
On our kernels that second LSR is most of the load: for the pressure solve's V-cycle (one
kernel, every level unrolled) 2.0 of llc's 2.6 s, and 18.5 of 19.6 s for a variant with one
loop per level, while instruction selection and register allocation take 0.3 s. It changes
nothing that the first pass has not done (the benches run as fast without it:
docs/benchmarks.md, "The kernels' load").

``skip_repeated_strength_reduction()`` passes ``-disable-lsr`` to that LLVM. The option only
turns off the code generator's LSR (``TargetPassConfig``); the one Taichi runs while it
compiles a kernel is added explicitly and stays. Taichi links LLVM statically and exports
none of it, and never parses LLVM options itself, so this finds LLVM's C entry point
``LLVMParseCommandLineOptions`` in taichi_python's ELF symbol table (present in the PyPI
wheels for Linux) and calls it once a process. Where it cannot (another platform, a stripped
library), nothing changes: kernels load as before, only slower. It is called for the CPU
backends only, because the option is process-wide and the CUDA backend's PTX code generator
reads it too.
"""

import ctypes
import functools
import mmap
import os
import sys

import numpy as np

OPTIONS = (b"-disable-lsr",)
ENTRY = b"LLVMParseCommandLineOptions"
ANCHOR = b"PyInit_taichi_python"  # an exported symbol of the same library: gives its load address

_ELF_SYMBOL = np.dtype([("name", "<u4"), ("info", "u1"), ("other", "u1"), ("section", "<u2"),
                        ("value", "<u8"), ("size", "<u8")])
_SHT_SYMTAB = 2
_DEFINED = (1, 2)  # STT_OBJECT, STT_FUNC


@functools.cache
def skip_repeated_strength_reduction() -> bool:
    """Turn off the JIT code generator's loop strength reduction in this process (once: later
    calls return the first one's answer); True when it is off, False where taichi_python's
    LLVM could not be reached."""
    if not sys.platform.startswith("linux") or sys.byteorder != "little":
        return False
    from taichi._lib.core import taichi_python

    path = taichi_python.__file__
    try:
        symbols = symbol_table(path, (ENTRY, ANCHOR))
        if symbols is None:
            return False
        base = load_address(path, symbols)
    except (OSError, ValueError):
        return False
    parse = ctypes.CFUNCTYPE(None, ctypes.c_int, ctypes.POINTER(ctypes.c_char_p), ctypes.c_char_p)(
        base + symbols[ENTRY][0])
    argv = (ctypes.c_char_p * (len(OPTIONS) + 1))(b"simcore", *OPTIONS)
    parse(len(argv), argv, b"")
    return True


def load_address(path: str, symbols: dict[bytes, tuple[int, int]]) -> int:
    """Where the loaded library ``path`` begins in this process (``symbols``: symbol_table's,
    with ANCHOR)."""
    # The loaded library's handle; RTLD_NOLOAD: never a second copy (OSError when not loaded).
    library = ctypes.CDLL(path, mode=os.RTLD_LAZY | os.RTLD_NOLOAD)
    return ctypes.cast(getattr(library, ANCHOR.decode()), ctypes.c_void_p).value - symbols[ANCHOR][0]


def symbol_table(path: str, names: tuple[bytes, ...]) -> dict[bytes, tuple[int, int]] | None:
    """The value (offset from the load address) and size of each named function or object in
    an ELF64 file's ``.symtab``, or None when one is missing (a stripped library)."""
    with open(path, "rb") as file, mmap.mmap(file.fileno(), 0, access=mmap.ACCESS_READ) as elf:
        if elf[:4] != b"\x7fELF" or elf[4] != 2:  # ELF, 64-bit
            return None
        section_offset = int.from_bytes(elf[0x28:0x30], "little")
        entry_size = int.from_bytes(elf[0x3A:0x3C], "little")
        count = int.from_bytes(elf[0x3C:0x3E], "little")
        sections = [elf[section_offset + i * entry_size:section_offset + (i + 1) * entry_size]
                    for i in range(count)]

        def extent(header: bytes) -> tuple[int, int]:
            return int.from_bytes(header[0x18:0x20], "little"), int.from_bytes(header[0x20:0x28], "little")

        for header in sections:
            if int.from_bytes(header[4:8], "little") != _SHT_SYMTAB:
                continue
            start, size = extent(header)
            symbols = np.frombuffer(elf[start:start + size], _ELF_SYMBOL)
            strings_start, strings_size = extent(sections[int.from_bytes(header[0x28:0x2C], "little")])
            strings = elf[strings_start:strings_start + strings_size]
            found = {}
            for name in names:
                at = strings.find(b"\0" + name + b"\0")
                if at < 0:
                    return None
                match = np.flatnonzero((symbols["name"] == at + 1) & (symbols["value"] != 0)
                                       & np.isin(symbols["info"] & 0xF, _DEFINED))
                if len(match) != 1:
                    return None
                found[name] = int(symbols["value"][match[0]]), int(symbols["size"][match[0]])
            return found
    return None
