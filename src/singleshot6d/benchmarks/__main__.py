"""``python -m singleshot6d.benchmarks``: the inference benchmark (:mod:`singleshot6d.benchmarks.inference`)."""
from singleshot6d.benchmarks.inference import main

if __name__ == "__main__":
    main()
