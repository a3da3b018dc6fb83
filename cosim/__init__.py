"""Co-simulation master, experiments and command line of the S-DMRAC project."""
import os

# The controller FMU keeps BLAS to one thread by itself while it computes
# (fmu_controller/blas_threads.py), so a user's host needs no setting.  The project's own
# processes (CLI, benchmark, Dask workers, tests) still start OpenBLAS single-threaded because
# they also run the controller core outside any FMU: the in-process loop, the yardstick the
# benchmark compares the FMUs with, must compute as the FMU does.  Set before numpy is
# imported; a value chosen by the user wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
