"""mavquad.flightcore.jitcache: njit of the same functions, with a disk cache that sees edits.

Each step runs a fresh interpreter (a cache is only read at start-up) over a small
package in a temporary directory: plain functions in ``common.py`` and ``laws.py`` (which
imports one by name), compiled in ``fast.py``, and a kernel in ``kernel.py`` (another
file) that calls the compiled ones.
numba's own ``cache=True`` keys on the defining file's mtime and size and would miss
every edit made here (same size, mtime put back).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

from mavquad.flightcore.jitcache import source_key

ROOT = Path(__file__).resolve().parents[1]

COMMON = """\
K = 1.0


def gain(x):
    return x + K
"""

LAWS = """\
from common import gain


def law(x):
    return 2.0 * gain(x)
"""

FAST = """\
import common
import laws
from mavquad.flightcore.jitcache import njit_functions

_c = njit_functions([common.gain, laws.law], deps=[__file__], fastmath=False)
law_fast = _c["law"]
"""

KERNEL = """\
import fast
from mavquad.flightcore.jitcache import njit_functions
from fast import law_fast


def kernel(x):
    return 10.0 * law_fast(x)


kernel_fast = njit_functions([kernel], deps=[__file__, fast.__file__, fast.laws.__file__,
                                             fast.common.__file__])["kernel"]
"""

RUN = """\
import json
import fast, kernel, laws
print(json.dumps({
    "law": fast.law_fast(1.0), "kernel": kernel.kernel_fast(1.0),
    "plain": laws.law(1.0),
    "same_code": fast.law_fast.py_func.__code__ is laws.law.__code__,
    "law_hits": sum(fast.law_fast.stats.cache_hits.values()),
    "kernel_hits": sum(kernel.kernel_fast.stats.cache_hits.values()),
}))
"""


def _run(d: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(d))
    env.pop("NUMBA_CACHE_DIR", None)
    out = subprocess.run([sys.executable, "run.py"], cwd=d, env=env, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def _edit_keeping_stamp(path: Path, old: str, new: str) -> None:
    """Replace text by text of the same length and put the mtime back: invisible to a
    cache keyed on mtime and size."""
    assert len(old) == len(new)
    st = path.stat()
    path.write_text(path.read_text().replace(old, new))
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))


def test_cache_is_used_and_every_edit_recompiles(tmp_path: Path) -> None:
    for name, text in (("common.py", COMMON), ("laws.py", LAWS), ("fast.py", FAST),
                       ("kernel.py", KERNEL), ("run.py", RUN)):
        (tmp_path / name).write_text(textwrap.dedent(text))

    cold = _run(tmp_path)
    assert cold == {"law": 4.0, "kernel": 40.0, "plain": 4.0, "same_code": True,
                    "law_hits": 0, "kernel_hits": 0}
    warm = _run(tmp_path)
    assert warm["law_hits"] == 1 and warm["kernel_hits"] == 1  # loaded, not compiled
    assert warm["kernel"] == 40.0

    # an edit to a helper the law imports (a module constant): the law and the kernel in
    # another file both recompile
    _edit_keeping_stamp(tmp_path / "common.py", "K = 1.0", "K = 3.0")
    edited = _run(tmp_path)
    assert (edited["law"], edited["kernel"], edited["plain"]) == (8.0, 80.0, 8.0)
    assert edited["law_hits"] == 0 and edited["kernel_hits"] == 0

    # an edit to the file that compiles (its jit options), not to the laws, changes the
    # key as well (numba's own stamp would load the old machine code)
    files = [tmp_path / n for n in ("common.py", "laws.py", "fast.py")]
    before = source_key(files, extra=repr([("fastmath", False)]))
    _edit_keeping_stamp(tmp_path / "fast.py", "fastmath=False", "fastmath=True ")
    assert source_key(files, extra=repr([("fastmath", False)])) != before
    assert source_key(files[:2], extra=repr([("fastmath", False)])) != source_key(
        files[:2], extra=repr([("fastmath", True)]))


def test_old_cache_versions_are_pruned_the_recently_used_kept(tmp_path: Path) -> None:
    """Six versions of the generated laws module and of the batch kernel folder: the four
    most recently used of each stay, with their numba files; the others go, with theirs."""
    from mavquad.flightcore.jitcache import KEEP_VERSIONS, mark_used, prune_versions

    pyc = tmp_path / "__pycache__"
    pyc.mkdir()
    for i in range(6):
        f = tmp_path / f"laws_{i:016x}.py"
        f.write_text("")
        (pyc / f"laws_{i:016x}.pid_update-12.py311.nbi").write_text("")
        d = tmp_path / f"batch-{i:016x}"
        (d / "__pycache__").mkdir(parents=True)
        (d / "kernel_pid.py").write_text("")
        for p in (f, d):
            os.utime(p, (1_000_000 + i, 1_000_000 + i))
    mark_used(tmp_path / f"laws_{0:016x}.py")  # the oldest, used just now: kept
    removed = prune_versions(tmp_path, "laws_") + prune_versions(tmp_path, "batch-")
    laws = sorted(p.name for p in tmp_path.glob("laws_*.py"))
    assert laws == [f"laws_{i:016x}.py" for i in (0, 3, 4, 5)]
    assert sorted(p.name.split(".")[0] for p in pyc.iterdir()) == [p[:-3] for p in laws]
    assert sorted(p.name for p in tmp_path.glob("batch-*")) == [
        f"batch-{i:016x}" for i in range(6 - KEEP_VERSIONS, 6)]
    assert len(removed) == 2 * 2 + 2  # two modules with their index files, two folders
