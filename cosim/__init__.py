"""Co-simulation master, experiments and command line of the S-DMRAC project."""
import os

# The controller's matrices are small, so a multi-threaded BLAS gains nothing (a training
# round takes as long with two threads); a single-threaded OpenBLAS also avoids a heap
# corruption seen at exit of processes that loaded the FMUs (OpenBLAS tearing its thread
# pool down).  Set before numpy is imported; a value chosen by the user wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
