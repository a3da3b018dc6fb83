"""The project's benchmarks: ``sdmrac bench`` (:mod:`benchmarks.bench` and the modules it runs)
and stand-alone scripts (``python benchmarks/NAME.py``), each saying what it measures."""
