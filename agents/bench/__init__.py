"""Timing harness for the benchmark scripts: interleaved cases, summaries, targets and the JSON
they write (``timing``), per-step timings of episodes (``step_timings``)."""
