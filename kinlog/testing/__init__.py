"""Generators for tests and benchmarks: known-answer inputs, not part of the pipeline.

- ``kinlog.testing.aligned``: synthetic aligned sessions (every sensor already in the reference
  frame, on one timeline) with known per-sensor noise, bias, dropouts and swaps, for the fuse
  stage; ``rmse`` against their truth.
- ``kinlog.testing.walker``: an analytic treadmill walker whose gait metrics, bone lengths and
  angles have closed-form answers, for the metrics and the report.

Nothing in the pipeline imports this package; it depends only on ``kinlog.joints`` and
``kinlog.types`` (pure numpy), so stage, metric and report tests can all use it.
"""
