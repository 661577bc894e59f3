"""glibc's mmap threshold fixed for a batch run (``fishtrack.batch.malloc``).

Reference: glibc's own statistics (``mallinfo2``'s ``hblks``, the blocks it serves by
``mmap``): with the threshold fixed at 128 KiB, a 1 MiB block freed and then a 512 KiB one
allocated is still served by ``mmap`` — with the default dynamic threshold the free raises it
to 1 MiB and the 512 KiB block comes from the heap. Run in a subprocess (the setting is
process-wide).
"""

import subprocess
import sys
import textwrap

import pytest

from fishtrack.batch.malloc import fix_mmap_threshold

CODE = textwrap.dedent("""
    import ctypes, ctypes.util, sys
    libc = ctypes.CDLL(ctypes.util.find_library("c"))
    class MallInfo2(ctypes.Structure):
        _fields_ = [(n, ctypes.c_size_t) for n in
                    ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks",
                     "uordblks", "fordblks", "keepcost")]
    libc.mallinfo2.restype = MallInfo2
    libc.malloc.restype = ctypes.c_void_p
    libc.malloc.argtypes = [ctypes.c_size_t]
    libc.free.argtypes = [ctypes.c_void_p]
    threshold, big_bytes, mid_bytes = (int(v) for v in sys.argv[2:5])
    if sys.argv[1] == "fixed":
        from fishtrack.batch.malloc import fix_mmap_threshold
        assert fix_mmap_threshold(threshold)
    big = libc.malloc(big_bytes)
    libc.free(big)
    before = libc.mallinfo2().hblks
    mid = libc.malloc(mid_bytes)
    print(libc.mallinfo2().hblks - before)
    libc.free(mid)
""")


def _mmapped_blocks(mode, threshold=128 * 1024, big=1 << 20, mid=512 * 1024):
    try:
        r = subprocess.run([sys.executable, "-c", CODE, mode, str(threshold), str(big), str(mid)],
                           capture_output=True, text=True, timeout=60)
    except OSError as exc:  # pragma: no cover
        pytest.skip(f"cannot start a subprocess: {exc}")
    if r.returncode != 0 and "mallinfo2" in r.stderr:
        pytest.skip("not glibc ≥ 2.33 (no mallinfo2)")
    assert r.returncode == 0, r.stderr
    return int(r.stdout.strip())


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt: Linux only")
def test_fixed_threshold_keeps_large_blocks_on_mmap():
    assert _mmapped_blocks("default") == 0  # the dynamic threshold rose to 1 MiB
    assert _mmapped_blocks("fixed") == 1


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt: Linux only")
def test_the_batch_default_keeps_xla_sized_buffers_off_mmap():
    """The run's default (32 MiB) serves blocks of XLA's per-call sizes at 320×240 (1–5 MiB)
    from the heap, also the first time after a larger one was freed: at 128 KiB each was a
    fresh mapping, page-faulted again on every call (docs/batch.md, round 18)."""
    from fishtrack.core.config.batch import BatchConfig

    t = BatchConfig().malloc_mmap_threshold_bytes
    assert t == 32 * 1024 * 1024
    assert _mmapped_blocks("fixed", t, 8 << 20, 4 << 20) == 0
    assert _mmapped_blocks("fixed", t, 2 << 20, 1 << 20) == 0
    assert _mmapped_blocks("fixed", 128 * 1024, 8 << 20, 4 << 20) == 1  # the old default


def test_zero_leaves_malloc_alone():
    assert fix_mmap_threshold(0) is False


@pytest.mark.parametrize("bad", [-1, 32 * 1024 * 1024 + 1])
def test_a_threshold_glibc_would_refuse_is_an_error(bad):
    from fishtrack.core.config.batch import BatchConfig

    with pytest.raises(ValueError, match=f"malloc_mmap_threshold_bytes must be 0 .* got {bad}"):
        BatchConfig(malloc_mmap_threshold_bytes=bad)


KEEP = textwrap.dedent("""
    import ctypes, ctypes.util, resource, sys
    libc = ctypes.CDLL(ctypes.util.find_library("c"))
    libc.malloc.restype = ctypes.c_void_p
    libc.malloc.argtypes = [ctypes.c_size_t]
    libc.free.argtypes = [ctypes.c_void_p]
    libc.memset.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_size_t]
    if sys.argv[1] == "keep":
        from fishtrack.batch.malloc import keep_freed_memory
        assert keep_freed_memory() and keep_freed_memory()
    n = 48 << 20  # above glibc's 32 MiB mmap ceiling
    p = libc.malloc(n); libc.memset(p, 1, n); libc.free(p)
    f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    p = libc.malloc(n); libc.memset(p, 1, n); libc.free(p)
    print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0)
""")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt: Linux only")
def test_keep_freed_memory_reuses_a_large_block_without_page_faults():
    # Reference: the kernel's count of minor page faults (getrusage) while a 48 MiB block is
    # allocated, written and freed a second time: by default it is a fresh mmap (≈ 12,000
    # faults of 4 KiB, fewer with transparent huge pages); kept, the freed block is reused.
    def faults(mode):
        r = subprocess.run([sys.executable, "-c", KEEP, mode], capture_output=True, text=True,
                           timeout=60)
        assert r.returncode == 0, r.stderr
        return int(r.stdout.strip())

    default = faults("default")
    kept = faults("keep")
    assert kept < 100, kept
    if default < 1000:  # transparent huge pages for every mapping (THP "always")
        pytest.skip(f"a fresh 48 MiB mmap took only {default} faults here (huge pages)")
    assert default > 10 * max(kept, 10), (default, kept)
