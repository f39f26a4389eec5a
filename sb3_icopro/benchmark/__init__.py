"""The benchmark: the matrix task x algorithm x labeler x label budget x seed, its plots and its tables::

    python -m sb3_icopro.benchmark --mode smoke                  # the matrix runner (sb3_icopro.benchmark.run)
    python -m sb3_icopro.benchmark.plot RESULTS.csv --table      # figures and markdown tables
    python -m sb3_icopro.benchmark.labels_to_target RESULTS.csv  # labels used until the target score
    python -m sb3_icopro.benchmark.cells --check tests/data/benchmark_cells.json

The tasks' settings are their entries in the repository's ``zoo_configs/`` (:mod:`sb3_icopro.benchmark.tasks`);
results go to ``benchmarks/results/`` of the checkout. The plots need the ``bench`` extra (pandas, scipy), a Ray
cluster the ``cluster`` extra; neither is imported here.
"""
