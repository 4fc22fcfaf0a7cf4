"""A CasADi function as compiled C, built once per source (``controller.nmpc.jit``).

CasADi's own JIT compiles anew for every process, and the RTI's QP terms take about a
minute to compile (``gcc -O1``; longer at ``-O2``, for no measured gain): far too long
for a flight's start. The C code CasADi generates is the same for the same problem, so
the library is kept under its source's SHA-256 in a cache directory and loaded with
``casadi.external`` from then on (milliseconds).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Any

from offboard.validation import InvalidValue

FLAGS = ("-O1", "-fPIC", "-shared")


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/flmpc/nmpc`` (``~/.cache/flmpc/nmpc`` without it)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "flmpc" / "nmpc"


def compiled(ca: Any, function: Any, cache_dir: Path) -> Any:
    """``function`` (a ``casadi.Function``) loaded from its compiled library, which is
    built first if the cache has none for this source. A missing C compiler (``$CC``,
    default ``cc``) is :class:`InvalidValue` on ``controller.nmpc.jit``."""
    generator = ca.CodeGenerator(f"{function.name()}.c", {"with_header": False})
    generator.add(function)
    source = generator.dump()
    digest = hashlib.sha256(source.encode()).hexdigest()[:16]
    library = cache_dir / f"{function.name()}_{digest}.so"
    if not library.exists():
        compiler = os.environ.get("CC", "cc")
        if shutil.which(compiler) is None:
            raise InvalidValue("controller.nmpc.jit", True, f"a C compiler on PATH ({compiler})")
        cache_dir.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=cache_dir) as tmp:
            c_file, built = Path(tmp) / "source.c", Path(tmp) / library.name
            c_file.write_text(source, encoding="utf-8")
            subprocess.run([compiler, *FLAGS, str(c_file), "-o", str(built), "-lm"], check=True)
            # atomic: flights started side by side may build the same library at once
            os.replace(built, library)
    return ca.external(function.name(), str(library))
