"""The typer front end of dsreplay (thin: all work happens in the library).

The command line runs OpenBLAS on one thread unless the user's environment says otherwise
(``OPENBLAS_NUM_THREADS``, read when numpy is first imported, which this package precedes):
dsreplay's matrices are small (the analysis already limits BLAS to one thread with
threadpoolctl), its own threads and processes use the cores, and OpenBLAS' idle workers
spin after every call: 0.35 s of CPU on the 1-minute sample's fit, 0.7 s on the hour's.

It also asks numpy not to back its large arrays with transparent huge pages, unless the
user's environment says otherwise (``NUMPY_MADVISE_HUGEPAGE``, read at numpy's import): each
first touch of a huge page zeroes 2 MiB at once, and on the hour's fit the kernel spent 19 %
of all CPU zeroing them; with 4 KiB pages the fit's system time fell from 1.3-1.6 s to
0.7-0.8 s and its wall time by 0.3 s (interleaved runs, quiet machine), twice the page
faults but far less zeroing, the same peak RSS.
"""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("NUMPY_MADVISE_HUGEPAGE", "0")
