"""The core layer beside ``geometry.py`` and ``metrics.py``: the rasteriser, the pose refinement, the
nearest-neighbour search, detection metrics, BOP CSV, camera files, thread and hardware settings, config
errors and resolvers. Nothing here imports a layer above."""
