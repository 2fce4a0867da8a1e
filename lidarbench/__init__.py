import os

# numpy asks the kernel for transparent huge pages on every large array; on these VMs (THP "madvise", a page
# cache of many GB) each such page fault stalls in memory compaction: a 15 s twin's dense-map voxel table took
# 10 s to fill with them and 2 s without, most of it system time (bench: NUMPY_MADVISE_HUGEPAGE=1 vs 0). numpy
# reads the setting once, at its import; a user's own value wins.
os.environ.setdefault("NUMPY_MADVISE_HUGEPAGE", "0")
