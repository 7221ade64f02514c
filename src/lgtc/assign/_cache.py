"""Keep numba's on-disk cache of the exact solver's kernels consistent with their sources.

numba (``cache=True``) re-compiles a function when *its own* source file changes, but a cached
caller keeps the compiled code of callees in other files: after an edit of ``_bounds.py`` the
cached ``_solve.solve_one`` would still run the old bound. So a digest of all kernel sources
is stored beside the cache, and when it changes every cache file of these modules is removed.
Only the default cache location (``__pycache__`` next to the sources) and ``NUMBA_CACHE_DIR``
are handled.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

KERNEL_MODULES = ("_kernels", "_bounds", "_bnb", "_prepare", "_solve", "_relax")
_STAMP = "lgtc_assign_kernels.sha1"


def drop_stale_cache() -> None:
    """Remove cached kernels compiled from other sources than the current ones."""
    here = Path(__file__).resolve().parent
    try:
        digest = hashlib.sha1(
            b"".join((here / f"{m}.py").read_bytes() for m in KERNEL_MODULES)
        ).hexdigest()
    except OSError:
        return
    dirs = [here / "__pycache__"]
    if os.environ.get("NUMBA_CACHE_DIR"):  # numba's sub-folder for this source folder
        sub = f"{here.name}_{hashlib.sha1(str(here).encode()).hexdigest()}"
        dirs.append(Path(os.environ["NUMBA_CACHE_DIR"]) / sub)
    for d in dirs:
        stamp = d / _STAMP
        try:
            if stamp.exists() and stamp.read_text() == digest:
                continue
            if d.is_dir():
                for m in KERNEL_MODULES:
                    for f in (*d.glob(f"{m}.*.nbi"), *d.glob(f"{m}.*.nbc")):
                        f.unlink(missing_ok=True)
            d.mkdir(parents=True, exist_ok=True)
            stamp.write_text(digest)
        except OSError:  # read-only location: numba falls back to its own cache directory
            continue
