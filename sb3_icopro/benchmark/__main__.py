"""``python -m sb3_icopro.benchmark ARGS``: the matrix runner (:func:`sb3_icopro.benchmark.run.main`)."""

from sb3_icopro.benchmark.run import main

if __name__ == "__main__":
    main()
