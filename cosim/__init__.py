"""Co-simulation master, experiments and command line of the S-DMRAC project."""
import os

# The controller FMU limits BLAS to one thread by itself while it computes
# (fmu_controller/blas_threads.py), so a user's host needs no setting.  The project's own
# processes still start OpenBLAS single-threaded, for what the FMU cannot cover: the
# in-process loop (the benchmark's yardstick, experiments, tests) runs the controller core
# outside any FMU, and an OpenBLAS thread pool that was never started cannot abort the
# process while it is torn down at exit, after pythonfmu freed its instances.  Set before
# numpy is imported; a value chosen by the user wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
