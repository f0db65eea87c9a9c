"""Benchmarks of the product's own code paths: the shared harness (``slam.benchmarks.harness``), the peer SLAM
systems run under one fair protocol (``slam.benchmarks.peers``) and the per-stage bench behind
``locnet-slam bench`` (``slam.benchmarks.stages``). The scripts in ``tools/bench_*.py`` are thin entry points
over these modules."""
